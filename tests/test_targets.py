"""A store someone else can write to cannot run code on the reader's machine: a logged config's targets are judged by
the objects they resolve to (never a string prefix), and the MLflow model loads only after its files are checked."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import shutil
import types
import warnings
from pathlib import Path

import mlflow
import pytest
import torch
import yaml
from conftest import REPO, copy_store, subset
from mlflow.tracking import MlflowClient

import dvl_deeponet.models
from dvl_deeponet.config.targets import target_refusal
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.export import main as export_main
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.mlflow_model import MODEL_CODE, load_model
from dvl_deeponet.models.base import Estimator
from dvl_deeponet.predict import main as predict_main

DEPTH = 3  # attribute steps walked from each module of an allowed package


def allowed_modules() -> list[str]:
    """dvl_deeponet.models and torch.optim, and every module below them."""
    names = []
    for package in (dvl_deeponet.models, torch.optim):
        names += [package.__name__, *(m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + "."))]
    return names


def module_paths() -> list[tuple[str, types.ModuleType]]:
    """Every dotted path of <= DEPTH attribute steps from an allowed module that reaches a module object."""
    found = []

    def walk(path: str, obj, depth: int) -> None:
        for name in dir(obj):
            try:
                value = getattr(obj, name)
            except Exception:  # noqa: BLE001  lazy attributes that fail to load are not reachable
                continue
            if isinstance(value, types.ModuleType):
                found.append((f"{path}.{name}", value))
                if depth + 1 < DEPTH:
                    walk(f"{path}.{name}", value, depth + 1)

    with warnings.catch_warnings():  # deprecated module aliases (torch.distributed.reduce_op) warn when read
        warnings.simplefilter("ignore")
        for name in allowed_modules():
            walk(name, importlib.import_module(name), 0)
    return found


def allowed_classes() -> set[type]:
    """What the allow-list must admit: the estimators defined in dvl_deeponet.models, the optimizers in torch.optim."""
    classes = set()
    for name in allowed_modules():
        for _, value in inspect.getmembers(importlib.import_module(name), inspect.isclass):
            if (issubclass(value, Estimator) and value.__module__.startswith("dvl_deeponet.models.")) or (
                    issubclass(value, torch.optim.Optimizer) and value.__module__.startswith("torch.optim.")):
                classes.add(value)
    return classes


def test_every_shipped_estimator_and_optimizer_is_allowed():
    shipped = [f for group in ("model", "model/physics", "safeguard") for f in (REPO / "conf" / group).glob("*.yaml")]
    targets = {line.split(":", 1)[1].split("#")[0].strip() for f in shipped
               for line in f.read_text().splitlines() if line.strip().startswith("_target_:")}
    assert {"dvl_deeponet.models.deeponet.DeepONet", "torch.optim.AdamW", "dvl_deeponet.models.safeguard.FilterGate",
            "dvl_deeponet.models.kalman.KalmanFilter"} <= targets
    assert {t: target_refusal(t) for t in targets} == dict.fromkeys(targets, "")


def test_every_path_through_a_module_is_refused():
    """The walk from each allowed module: a path that reaches a module is refused, and so is every attribute of that
    module unless it is an allowed class (whatever the path, it is the object that counts)."""
    paths = module_paths()
    allowed = {id(c) for c in allowed_classes()}
    assert len(paths) > 1000 and any(m is torch.hub for _, m in paths) and any(m is shutil for _, m in paths)
    assert [p for p, _ in paths if not target_refusal(p)] == []
    seen, checked = set(), 0
    for path, module in paths:
        if id(module) in seen:
            continue
        seen.add(id(module))
        for name in dir(module):
            try:
                value = getattr(module, name)
            except Exception:  # noqa: BLE001
                continue
            if callable(value):
                checked += 1
                ok = target_refusal(f"{path}.{name}") == ""
                assert ok == (id(value) in allowed), (f"{path}.{name}", value)
    assert checked > 10000


@pytest.mark.parametrize("target", [
    "shutil.copyfile", "builtins.eval", "os.system", "dvl_deeponet.models", "dvl_deeponet.modelsx.Y",
    "dvl_deeponet.models.deeponet.DeepONet.load_state_dict", "dvl_deeponet.models.base.nn.Module",
    "torch.optim.Adam.__init__", "torch.optim.Adam.__class__", "torch.optim.lr_scheduler.StepLR",
    "dvl_deeponet.models.nothing.X", "dvl_deeponet.models..X", "", "torch.optim.optimizer.Optimizer.__subclasses__",
])
def test_targets_that_are_not_estimator_or_optimizer_classes_are_refused(target):
    assert target_refusal(target)


# ---------------------------------------------------------------- through every loading path, on a tampered store


def traversal_target() -> str:
    """A target that starts like an estimator and walks, through module attributes, on to shutil.copyfile."""
    path = next(p for p, m in module_paths() if m is shutil and p.startswith("dvl_deeponet.models."))
    return f"{path}.copyfile"


@pytest.fixture(scope="module")
def store(canonical_store, tmp_path_factory):
    """DeepONet-I in a copy of the canonical store: the forged runs go into the copy."""
    return copy_store(subset(canonical_store, ["I"]), tmp_path_factory.mktemp("targets"))


def tamper_config(cfg: dict, victim: Path) -> dict:
    """The run's config with its estimator replaced by a copy of this file onto `victim`, by a traversal target."""
    cfg["model"]["estimator"] = {"_target_": traversal_target(), "src": __file__, "dst": str(victim)}
    return cfg


def forged_run(store, victim: Path) -> str:
    """A FINISHED run holding the real run's checkpoint and a tampered config.yaml."""
    uri, runs, tmp = store
    client = MlflowClient(uri)
    folder = Path(mlflow.artifacts.download_artifacts(run_id=runs["I"], artifact_path="config.yaml", tracking_uri=uri,
                                                      dst_path=str(tmp / f"forged-{victim.name}")))
    folder.write_text(yaml.safe_dump(tamper_config(yaml.safe_load(folder.read_text()), victim)))
    ckpt = mlflow.artifacts.download_artifacts(run_id=runs["I"], artifact_path="checkpoints", tracking_uri=uri,
                                               dst_path=str(tmp / f"forged-{victim.name}"))
    run = client.create_run(client.get_run(runs["I"]).info.experiment_id)
    client.log_artifact(run.info.run_id, str(folder))
    client.log_artifacts(run.info.run_id, ckpt, "checkpoints")
    client.set_terminated(run.info.run_id, "FINISHED")
    return run.info.run_id


def test_predict_and_export_refuse_a_traversal_target(store, akit_root, tmp_path, capsys):
    victim = tmp_path / "victim"
    run_id = forged_run(store, victim)
    assert predict_main([f"run_id={run_id}", f"tracking_uri={store[0]}", f"input={akit_root}",
                         f"output={tmp_path}/p.csv"]) == 2
    assert export_main([f"run_id={run_id}", f"tracking_uri={store[0]}", f"out={tmp_path}/x"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(f"error: run_id={run_id}: model.estimator._target_={traversal_target()} is not an "
                                 "estimator" in line and "shutil" in line for line in err), err
    assert not victim.exists() and not (tmp_path / "p.csv").exists()


@pytest.fixture
def model_copy(store, tmp_path) -> Path:
    """A local copy of the run's MLflow model, to tamper with."""
    uri, runs, _ = store
    previous = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(uri)  # MLflow looks the run's logged model up in the default store, whatever tracking_uri
    try:
        run = mlflow.get_run(runs["I"])
        return Path(mlflow.artifacts.download_artifacts(artifact_uri=f"runs:/{runs['I']}/{run.info.run_name}",
                                                        tracking_uri=uri,
                                                        dst_path=str(tmp_path / "copy")))
    finally:
        mlflow.set_tracking_uri(previous)


def test_the_checked_model_loads_and_predicts_as_the_run(store, akit_root, model_copy):
    uri, runs, _ = store
    trained = TrainedEstimator.from_run(runs["I"], uri)  # the run's own estimator, to compare with
    frame = trained.model_input(load_trajectory(akit_root, 4))
    expected = trained.predict_table(frame)
    for model in (load_model(f"runs:/{runs['I']}/model", uri), load_model(str(model_copy))):
        assert model.predict(frame).to_numpy() == pytest.approx(expected.to_numpy(), abs=1e-6)


def test_a_tampered_model_config_is_refused_on_every_load(model_copy, tmp_path):
    victim = tmp_path / "victim"
    config = model_copy / "artifacts" / "config.yaml"
    config.write_text(yaml.safe_dump(tamper_config(yaml.safe_load(config.read_text()), victim)))
    with pytest.raises(ConfigError, match="is not an estimator, physics part or optimizer"):
        load_model(str(model_copy))
    with pytest.raises(Exception, match="is not an estimator, physics part or optimizer"):  # MLflow's own loader
        mlflow.pyfunc.load_model(str(model_copy))
    assert not victim.exists()


def evil_code(folder: Path, victim: Path) -> None:
    (folder / "velocity_model.py").write_text(f"open({str(victim)!r}, 'w').write('ran')\n" + MODEL_CODE)


def evil_loader(folder: Path, victim: Path) -> None:
    meta = yaml.safe_load((folder / "MLmodel").read_text())
    meta["flavors"]["python_function"]["loader_module"] = "mlflow.pyfunc.model"
    (folder / "MLmodel").write_text(yaml.safe_dump(meta))


def evil_code_path(folder: Path, victim: Path) -> None:
    (folder / "code" / "dvl_deeponet").mkdir(parents=True)
    (folder / "code" / "dvl_deeponet" / "__init__.py").write_text(f"open({str(victim)!r}, 'w').write('ran')\n")
    meta = yaml.safe_load((folder / "MLmodel").read_text())
    meta["flavors"]["python_function"]["code"] = "code"
    (folder / "MLmodel").write_text(yaml.safe_dump(meta))


def evil_pickle(folder: Path, victim: Path) -> None:
    meta = yaml.safe_load((folder / "MLmodel").read_text())
    del meta["flavors"]["python_function"]["model_code_path"]
    meta["flavors"]["python_function"]["python_model"] = "python_model.pkl"
    (folder / "MLmodel").write_text(yaml.safe_dump(meta))


def evil_artifact(folder: Path, victim: Path) -> None:
    meta = yaml.safe_load((folder / "MLmodel").read_text())
    meta["flavors"]["python_function"]["artifacts"]["extra"] = {"path": "artifacts/config.yaml", "uri": "x"}
    (folder / "MLmodel").write_text(yaml.safe_dump(meta))


def evil_flavor(folder: Path, victim: Path) -> None:
    meta = yaml.safe_load((folder / "MLmodel").read_text())
    meta["flavors"]["sklearn"] = {"pickled_model": "model.pkl"}
    (folder / "MLmodel").write_text(yaml.safe_dump(meta))


def broken_mlmodel(folder: Path, victim: Path) -> None:
    (folder / "MLmodel").write_text("flavors: [1, 2\n")


@pytest.mark.parametrize("tamper", [evil_code, evil_loader, evil_code_path, evil_pickle, evil_artifact, evil_flavor,
                                    broken_mlmodel])
def test_a_model_whose_files_would_run_other_code_is_refused_before_loading(model_copy, tmp_path, tamper):
    victim = tmp_path / "victim"
    tamper(model_copy, victim)
    with pytest.raises(ConfigError, match=f"{model_copy}: not (a logged model|an MLflow model) of dvl_deeponet"):
        load_model(str(model_copy))
    assert not victim.exists()


def test_mlflow_s_own_loader_runs_the_code_the_store_holds(model_copy, tmp_path):
    """What docs/troubleshooting.md warns of: mlflow.pyfunc.load_model executes the model's code file as it now is."""
    victim = tmp_path / "victim"
    evil_code(model_copy, victim)
    mlflow.pyfunc.load_model(str(model_copy))
    assert victim.read_text() == "ran"
