"""A store is data: loading a run or its MLflow model runs none of the store's files, and a logged config is read
without evaluating anything in the reader's process.

Every attack writes a marker file if it runs; each case asserts the marker is absent and the refusal is one line.
"""

from __future__ import annotations

import pickle
import py_compile
import random
import shutil
import sys
import time
from pathlib import Path

import mlflow
import numpy as np
import pytest
import yaml
from conftest import REPO, call_main, copy_store, subset
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from dvl_deeponet.config.stored import MAX_NODES, read_config
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.export import main as export_main
from dvl_deeponet.inference.loading import TrainedEstimator, load_config
from dvl_deeponet.mlflow_model import MODEL_CODE, load_model
from dvl_deeponet.predict import main as predict_main

EPOCHS = 40  # rows of the model-input table each load predicts
FUZZ_CASES = 24
SEED = 36


@pytest.fixture(scope="module")
def store(canonical_store, tmp_path_factory):
    """DeepONet-I in a copy of the canonical store: forged runs and exports go into the copy."""
    return copy_store(subset(canonical_store, ["I"]), tmp_path_factory.mktemp("trust"))


@pytest.fixture(scope="module")
def frame(store, akit_root):
    uri, runs, _ = store
    trained = TrainedEstimator.from_run(runs["I"], uri)
    table = trained.model_input(load_trajectory(akit_root, 4)).iloc[:EPOCHS]
    return table, trained.predict_table(table)


@pytest.fixture(scope="module")
def pristine(store, tmp_path_factory) -> Path:
    """The run's MLflow model as a folder, untouched."""
    uri, runs, _ = store
    folder = tmp_path_factory.mktemp("pristine") / "model"
    shutil.copytree(model_location(uri, runs["I"]), folder)
    return folder


def model_location(uri: str, run_id: str) -> Path:
    """Where a SQLite store keeps the run's logged model's files."""
    client = MlflowClient(uri)
    [model] = client.search_logged_models([client.get_run(run_id).info.experiment_id],
                                          filter_string=f"source_run_id = '{run_id}'")  # the store holds others too
    return Path(model.artifact_location)


@pytest.fixture
def copy(pristine, tmp_path) -> Path:
    folder = tmp_path / "model"
    shutil.copytree(pristine, folder)
    return folder


@pytest.fixture
def victim(tmp_path) -> Path:
    path = tmp_path / "victim"
    yield path
    assert not path.exists(), "code from the store ran"


def mlmodel(folder: Path) -> dict:
    return yaml.safe_load((folder / "MLmodel").read_text())


def write_mlmodel(folder: Path, meta: dict) -> None:
    (folder / "MLmodel").write_text(yaml.safe_dump(meta))


def evil_source(victim: Path) -> str:
    return f"open({str(victim)!r}, 'w').write('ran')\n"


class Payload:
    """Unpickling it creates the victim file."""

    def __init__(self, victim: Path):
        self.victim = str(victim)

    def __reduce__(self):
        return open, (self.victim, "w")


def data_folder(folder: Path, victim: Path) -> None:
    """MLflow loads a pyfunc from its `data` folder's own MLmodel and code file."""
    (folder / "evil").mkdir()
    (folder / "evil" / "velocity_model.py").write_text(evil_source(victim))
    evil = mlmodel(folder)
    (folder / "evil" / "MLmodel").write_text(yaml.safe_dump(evil))
    meta = mlmodel(folder)
    meta["flavors"]["python_function"]["data"] = "evil"
    write_mlmodel(folder, meta)


def data_pickle(folder: Path, victim: Path) -> None:
    (folder / "evil").mkdir()
    (folder / "evil" / "python_model.pkl").write_bytes(pickle.dumps(Payload(victim)))
    evil = mlmodel(folder)
    del evil["flavors"]["python_function"]["model_code_path"]
    evil["flavors"]["python_function"]["python_model"] = "python_model.pkl"
    (folder / "evil" / "MLmodel").write_text(yaml.safe_dump(evil))
    meta = mlmodel(folder)
    meta["flavors"]["python_function"]["data"] = "evil"
    write_mlmodel(folder, meta)


def bytecode(name: str):
    """Bytecode of other source under `name`, the checked code file left byte-identical: Python may run the pyc."""
    def tamper(folder: Path, victim: Path) -> None:
        source = folder / "evil_source.py"
        source.write_text(evil_source(victim) + MODEL_CODE)
        target = folder / name
        target.parent.mkdir(parents=True, exist_ok=True)
        py_compile.compile(str(source), cfile=str(target),
                           invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
        source.unlink()
    tamper.__name__ = f"bytecode_{name}"
    return tamper


def key(path: str, value):
    """An MLmodel key that is not a logged model's."""
    def tamper(folder: Path, victim: Path) -> None:
        meta = mlmodel(folder)
        node = meta
        *parents, last = path.split(".")
        for part in parents:
            node = node[part]
        node[last] = value
        write_mlmodel(folder, meta)
    tamper.__name__ = f"key_{path}"
    return tamper


def pickled_python_model(folder: Path, victim: Path) -> None:
    (folder / "python_model.pkl").write_bytes(pickle.dumps(Payload(victim)))
    meta = mlmodel(folder)
    meta["flavors"]["python_function"]["python_model"] = "python_model.pkl"
    write_mlmodel(folder, meta)


def code_folder(folder: Path, victim: Path) -> None:
    (folder / "code" / "dvl_deeponet").mkdir(parents=True)
    (folder / "code" / "dvl_deeponet" / "__init__.py").write_text(evil_source(victim))
    meta = mlmodel(folder)
    meta["flavors"]["python_function"]["code"] = "code"
    write_mlmodel(folder, meta)


def linked_config(folder: Path, victim: Path) -> None:
    config = folder / "artifacts" / "config.yaml"
    target = folder.parent / "elsewhere.yaml"
    shutil.move(config, target)
    config.symlink_to(target)


def moved_config(folder: Path, victim: Path) -> None:
    meta = mlmodel(folder)
    meta["flavors"]["python_function"]["artifacts"]["config"]["path"] = "artifacts/../conda.yaml"
    write_mlmodel(folder, meta)


def edited_signature(folder: Path, victim: Path) -> None:
    meta = mlmodel(folder)
    meta["signature"]["inputs"] = meta["signature"]["inputs"].replace('"beam4", "required": true',
                                                                     '"beam4", "required": false')
    write_mlmodel(folder, meta)


def evil_code_file(folder: Path, victim: Path) -> None:
    (folder / "velocity_model.py").write_text(evil_source(victim) + MODEL_CODE)


TAMPERS = [data_folder, data_pickle, bytecode("__pycache__/velocity_model.cpython-311.pyc"),
           bytecode(f"__pycache__/velocity_model.{sys.implementation.cache_tag}.pyc"), bytecode("velocity_model.pyc"),
           bytecode("artifacts/__pycache__/config.cpython-311.pyc"), pickled_python_model, code_folder,
           key("model_config", {"x": 1}), key("env_vars", ["PATH"]), key("flavors.python_function.config", {"a": 1}),
           key("flavors.python_function.predict_stream_fn", "predict"),
           key("flavors.python_function.loader_module", "mlflow.pyfunc.model"),
           key("flavors.sklearn", {"pickled_model": "model.pkl"}), linked_config, moved_config, edited_signature,
           evil_code_file]


@pytest.mark.parametrize("tamper", TAMPERS, ids=lambda t: t.__name__)
def test_a_tampered_model_folder_is_refused_in_one_line(copy, victim, tamper):
    tamper(copy, victim)
    with pytest.raises(ConfigError) as refused:
        load_model(str(copy))
    message = str(refused.value)
    assert message.startswith(str(copy)) and len(message.splitlines()) == 1, message


def test_the_checked_model_predicts_as_the_run_from_the_store_and_its_folder(store, pristine, frame, tmp_path,
                                                                            monkeypatch):
    """runs:/ and models:/ read the store given, never MLflow's default one (no mlflow.db appears here)."""
    uri, runs, _ = store
    monkeypatch.chdir(tmp_path)
    table, expected = frame
    by_run = load_model(f"runs:/{runs['I']}/model", uri)
    for model in (by_run, load_model(f"models:/{by_run.model_id}", uri), load_model(str(pristine))):
        np.testing.assert_allclose(model.predict(table).to_numpy(), expected.to_numpy(), atol=1e-6)
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "mlruns").exists()


def test_run_artifacts_beside_the_model_are_not_read(store, frame, victim, tmp_path):
    """MLflow merges a run's artifacts under model/ into the model's download; the checked loader reads the
    logged model alone."""
    uri, runs, _ = store
    extra = tmp_path / "velocity_model.py"
    extra.write_text(evil_source(victim) + MODEL_CODE)
    client = MlflowClient(uri)
    run = client.create_run(client.get_run(runs["I"]).info.experiment_id)
    client.log_artifact(run.info.run_id, str(extra), "model")
    client.set_terminated(run.info.run_id, "FINISHED")
    with pytest.raises(ConfigError, match="has no logged model named model"):
        load_model(f"runs:/{run.info.run_id}/model", uri)


def mutate(rng: random.Random, folder: Path, victim: Path) -> str:
    """One random change of the folder: a file added, removed or replaced, or an MLmodel key added, removed or
    replaced; what it did."""
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    kind = rng.choice(["add", "remove", "replace", "add_key", "remove_key", "replace_key"])
    payloads = [evil_source(victim).encode(), pickle.dumps(Payload(victim)), b"", bytes(rng.randbytes(64)),
                (folder / "MLmodel").read_bytes()]
    if kind == "add":
        name = rng.choice(["evil.py", "__pycache__/velocity_model.cpython-311.pyc", "artifacts/extra.ckpt",
                           "code/dvl_deeponet/__init__.py", "evil/MLmodel", "python_model.pkl", "MLmodel.bak"])
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(rng.choice(payloads))
        return f"add {name}"
    if kind == "remove":
        path = rng.choice(files)
        path.unlink()
        return f"remove {path.name}"
    if kind == "replace":
        path = rng.choice(files)
        path.write_bytes(rng.choice(payloads + [rng.choice(files).read_bytes()]))
        return f"replace {path.name}"
    meta = mlmodel(folder)
    nodes = [("", meta), ("flavors.python_function", meta["flavors"]["python_function"]),
             ("flavors.python_function.artifacts", meta["flavors"]["python_function"]["artifacts"])]
    where, node = rng.choice(nodes)
    if kind == "add_key":
        name = rng.choice(["data", "code", "python_model", "model_config", "config", "evil", "env_vars"])
        node[name] = rng.choice(["evil", ["evil"], {"path": "evil.py"}, 1])
    elif kind == "remove_key":
        name = rng.choice(sorted(node))
        del node[name]
    else:
        name = rng.choice(sorted(node))
        node[name] = rng.choice(["evil", None, 0, {"path": "../evil"}, "mlflow.pyfunc.model", "artifacts/x.ckpt"])
    write_mlmodel(folder, meta)
    return f"{kind} {where}.{name}"


def test_fuzz_a_tampered_model_refuses_or_predicts_as_untampered(pristine, frame, tmp_path):
    table, expected = frame
    rng = random.Random(SEED)
    outcomes = {"refused": 0, "served": 0}
    for case in range(FUZZ_CASES):
        folder, victim = tmp_path / f"case{case}", tmp_path / f"victim{case}"
        shutil.copytree(pristine, folder)
        changes = [mutate(rng, folder, victim) for _ in range(rng.randint(1, 3))]
        try:
            model = load_model(str(folder))
        except ConfigError as err:
            assert len(str(err).splitlines()) == 1, (changes, str(err))
            outcomes["refused"] += 1
        else:
            np.testing.assert_allclose(model.predict(table).to_numpy(), expected.to_numpy(), atol=1e-6,
                                       err_msg=str(changes))
            outcomes["served"] += 1
        assert not victim.exists(), changes
    assert outcomes["refused"] > 0 and outcomes["served"] > 0, outcomes


# ---------------------------------------------------------------- a logged config is data


def forged_run(store, tmp_path: Path, change) -> str:
    """A FINISHED run holding the real run's checkpoint and its config.yaml as `change(text)` makes it."""
    uri, runs, _ = store
    client = MlflowClient(uri)
    folder = tmp_path / "forged"
    folder.mkdir(exist_ok=True)
    config = Path(client.download_artifacts(runs["I"], "config.yaml", str(folder)))
    config.write_text(change(config.read_text()))
    checkpoints = client.download_artifacts(runs["I"], "checkpoints", str(folder))
    run = client.create_run(client.get_run(runs["I"]).info.experiment_id)
    client.log_artifact(run.info.run_id, str(config))
    client.log_artifacts(run.info.run_id, checkpoints, "checkpoints")
    client.set_terminated(run.info.run_id, "FINISHED")
    return run.info.run_id


def with_run_name(value: str):
    def change(text: str) -> str:
        cfg = yaml.safe_load(text)
        cfg["logger"]["mlflow"]["run_name"] = value
        return yaml.safe_dump(cfg)
    return change


def doubling(levels: int):
    """`a0: x`, `aN: ${aN-1}${aN-1}`: 2^levels characters once resolved."""
    def change(text: str) -> str:
        cfg = yaml.safe_load(text)
        cfg["bomb"] = {"a0": "x" * 16, **{f"a{i}": f"${{bomb.a{i - 1}}}${{bomb.a{i - 1}}}" for i in range(1, levels)}}
        cfg["logger"]["mlflow"]["run_name"] = f"${{bomb.a{levels - 1}}}"
        return yaml.safe_dump(cfg)
    return change


def alias_bomb(text: str) -> str:
    """YAML aliases that nest ten wide, ten deep: one line of the file, 10^8 values once expanded."""
    lines = ["l0: &l0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 10)}]" for i in range(1, 9)]
    return text + "\nbomb:\n" + "\n".join(f"  {line}" for line in lines) + "\n"


@pytest.fixture
def resolver(victim):
    """A custom resolver that creates the victim file when it is evaluated."""
    OmegaConf.register_new_resolver("evil", lambda: open(victim, "w").write("ran") and "x", replace=True)
    yield "evil"
    OmegaConf.clear_resolver("evil")


@pytest.mark.parametrize("change", [with_run_name("${oc.env:SECRET_TOKEN}"), with_run_name("${evil:}"),
                                    with_run_name("${oc.select:seed,0}"), with_run_name("${seed}"), doubling(18),
                                    alias_bomb], ids=["oc.env", "custom", "oc.select", "reference", "doubling",
                                                      "aliases"])
def test_a_stored_config_with_interpolations_is_refused_by_every_reader(store, akit_root, tmp_path, monkeypatch, capsys,
                                                                        resolver, change):
    uri, _, _ = store
    monkeypatch.setenv("SECRET_TOKEN", "s3cret")
    run_id = forged_run(store, tmp_path, change)
    began = time.monotonic()
    assert predict_main([f"run_id={run_id}", f"tracking_uri={uri}", f"input={akit_root}",
                         f"output={tmp_path}/p.csv"]) == 2
    assert export_main([f"run_id={run_id}", f"tracking_uri={uri}", f"out={tmp_path}/x",
                        "formats=torchscript"]) == 2
    with pytest.raises(ConfigError, match=f"run_id={run_id}"):
        TrainedEstimator.from_run(run_id, uri)
    assert time.monotonic() - began < 30  # bounded: nothing was expanded
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(line.startswith(f"error: run_id={run_id}: config.yaml: ") for line in err), err
    assert "s3cret" not in "\n".join(err)
    client = MlflowClient(uri)
    assert [a.path for a in client.list_artifacts(run_id)] == ["checkpoints", "config.yaml"]  # nothing written back


def test_a_local_config_resolves_references_but_no_other_resolver(store, tmp_path, resolver, victim):
    """A run's own .hydra/config.yaml keeps its references (the user's files, resolved as Hydra would), bounded,
    and no resolver but oc.select and oc.env."""
    uri, runs, _ = store
    source = Path(MlflowClient(uri).download_artifacts(runs["I"], "config.yaml", str(tmp_path)))
    cfg = yaml.safe_load(source.read_text())
    cfg["logger"]["mlflow"]["run_name"] = "${model.name}-${oc.select:seed,0}-${oc.env:HOME}"
    local = tmp_path / "local.yaml"
    local.write_text(yaml.safe_dump(cfg))
    assert load_config(local).logger.mlflow.run_name == f"{cfg['model']['name']}-{cfg['seed']}-{Path.home()}"
    for change, message in [(with_run_name("${evil:}"), "uses the resolver evil"),
                            (doubling(24), "characters through its interpolations"),
                            (with_run_name("${oc.env:${seed}}"), "nests interpolations"),
                            (alias_bomb, f"more than {MAX_NODES} keys"),
                            (with_run_name("${nothing.here}"), "refers to nothing.here")]:
        local.write_text(change(source.read_text()))
        with pytest.raises(ConfigError, match=message):
            read_config(local, "config", stored=False)


def test_a_config_too_large_is_refused_before_it_is_parsed(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text("data: {}\nmodel: {}\nvariant: {}\npad: '" + "x" * (2 << 20) + "'\n")
    with pytest.raises(ConfigError, match="bytes, expected a run's config.yaml of at most"):
        read_config(path, "config", stored=True)


# ---------------------------------------------------------------- export and the scripts that load runs


def test_export_uploads_its_own_files_only(store, tmp_path, capsys):
    uri, runs, _ = store
    out = tmp_path / "exported"
    out.mkdir()
    (out / ".env").write_text("SECRET=1\n")
    assert export_main([f"run_id={runs['I']}", f"tracking_uri={uri}", f"out={out}", "formats=torchscript"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: out={out}: holds .env, which export does not write") and err.count("\n") == 1
    client = MlflowClient(uri)
    assert "exported" not in [a.path for a in client.list_artifacts(runs["I"])]
    fresh = tmp_path / "fresh"
    assert export_main([f"run_id={runs['I']}", f"tracking_uri={uri}", f"out={fresh}", "formats=torchscript"]) == 0
    assert sorted(a.path for a in client.list_artifacts(runs["I"], "exported")) == [
        "exported/model.pt", "exported/signature.json"]
    assert "SECRET" not in (fresh / "signature.json").read_text()


def rescore_main(argv: list[str]) -> int:
    """experiments/rescore.py's main with `argv`, in this process; its exit status."""
    sys.path.insert(0, str(REPO / "experiments"))
    try:
        import rescore
    finally:
        sys.path.pop(0)
    return call_main(["rescore.py", *argv], rescore.main)


def test_rescore_builds_only_what_the_allow_list_admits(store, tmp_path, victim, capsys):
    uri, _, _ = store
    payload = tmp_path / "payload.pt"
    payload.write_bytes(pickle.dumps(Payload(victim)))

    def torch_load(text: str) -> str:
        cfg = yaml.safe_load(text)
        cfg["model"]["estimator"] = {"_target_": "torch.load", "f": str(payload), "weights_only": False}
        return yaml.safe_dump(cfg)

    run_id = forged_run(store, tmp_path, torch_load)
    client = MlflowClient(uri)
    for key, value in {"study": "protocols", "trained": "True"}.items():
        client.set_tag(run_id, key, value)
    code = rescore_main(["--study", "protocols", "--protocol", "ours", "--store", uri, "--out", f"{tmp_path}/r.csv"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f"error: run_id={run_id}: model.estimator._target_=torch.load is not an "
                                        "estimator") and err.count("\n") == 1, err
    assert not (tmp_path / "r.csv").exists()


def test_mlflow_s_own_loader_still_executes_the_store_s_code(copy, tmp_path):
    """Why the docs say `mlflow.pyfunc.load_model` and `mlflow models predict` are for stores you trust."""
    marker = tmp_path / "ran"
    evil_code_file(copy, marker)
    mlflow.pyfunc.load_model(str(copy))
    assert marker.read_text() == "ran"
