"""members=K: seeds trained as one vectorized model equal the same seeds trained alone, run for run."""

from __future__ import annotations

import pytest
import torch
from conftest import call_main, quick_drift
from helpers import assert_reloads_its_test_predictions, runs_in
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.training.job import seed_block
from dvl_deeponet.training.members import not_vectorizable

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

EPOCHS = 3
# Float tolerance: vmap batches a member's convolutions and products with the others', which rounds differently;
# training amplifies it (measured: up to 3e-4 relative after 3 epochs, a loss 2e-6 apart after 34 steps).
REL = 2e-3
SEEDS = (0, 1, 2)
# DeepONet-I; the Vanilla-CNN on the Kalman filter with fresh training noise every epoch and W = 10 (residual
# form, a physics part tuned on validation, training samples remade each epoch).
MODELS = {"deeponet": [], "cnn_kf_aug": ["model=cnn_kf_aug"]}


def train(akit_root, parse_cache, tmp, name: str, *overrides: str) -> str:
    """Run the entry point into tmp/mlflow.db (EPOCHS epochs); the store's uri."""
    uri = f"sqlite:///{tmp}/mlflow.db"
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp)
        assert call_main(["dvl_deeponet.run", f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                          f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp}/{name}",
                          f"trainer.max_epochs={EPOCHS}", "trainer.enable_progress_bar=false", *quick_drift(1),
                          *overrides]) == 0
    return uri


@pytest.fixture(scope="module", params=list(MODELS))
def trained(request, akit_root, parse_cache, tmp_path_factory):
    """The seeds of one model trained vectorized (members=3) and each alone: {"stacked": runs, "alone": runs}."""
    overrides = MODELS[request.param]
    torch.set_num_threads(1)
    stacked = train(akit_root, parse_cache, tmp_path_factory.mktemp("stacked"), "stack", "members=3", *overrides)
    alone_tmp = tmp_path_factory.mktemp("alone")
    for seed in SEEDS:
        alone = train(akit_root, parse_cache, alone_tmp, f"s{seed}", f"seed={seed}", *overrides)
    return {"stacked": runs_in(stacked), "alone": runs_in(alone), "uri": stacked, "alone_uri": alone}


def history(run, uri: str, key: str) -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in MlflowClient(uri).get_metric_history(run.info.run_id, key)]


def test_each_member_is_its_seed_trained_alone(trained):
    stacked, alone = trained["stacked"], trained["alone"]
    assert [r.data.tags["seed"] for r in stacked] == [str(s) for s in SEEDS]
    assert [r.info.run_name for r in stacked] == [r.info.run_name for r in alone]  # named as the seeds alone
    for member, single in zip(stacked, alone, strict=True):
        assert member.info.status == "FINISHED" and member.data.tags["members"] == "0,1,2"
        assert "members" not in single.data.tags
        m, s = member.data.metrics, single.data.metrics
        assert m["val/best_epoch"] == s["val/best_epoch"]
        for key in ("val/vrmse_best", "test/vrmse", "test/vmae", "train/loss", "val/loss"):
            assert m[key] == pytest.approx(s[key], rel=REL), key
        assert set(m) == set(s)  # every metric of the run alone (e.g. per test trajectory), no other
    for key in ("val/vrmse", "train/loss", "val/best_epoch"):  # the epoch history: a value per epoch, same steps
        got, want = history(stacked[0], trained["uri"], key), history(alone[0], trained["alone_uri"], key)
        assert [step for step, _ in got] == [step for step, _ in want] == list(range(EPOCHS))
        assert [v for _, v in got] == pytest.approx([v for _, v in want], rel=REL)
    members_differ = {r.data.metrics["test/vrmse"] for r in stacked}
    assert len(members_differ) == len(SEEDS)  # different seeds: different members


def test_a_member_checkpoint_reloads_alone(trained, akit_root):
    member = trained["stacked"][1]
    loaded = TrainedEstimator.from_run(member.info.run_id, trained["uri"])
    assert_reloads_its_test_predictions(loaded, member.info.run_id, trained["uri"], akit_root)
    ensemble = TrainedEstimator.from_runs([r.info.run_id for r in trained["stacked"]], trained["uri"])
    assert len(ensemble.estimator.members) == len(SEEDS)


def test_estimators_that_cannot_be_vectorized_say_why(compose_cfg):
    from dvl_deeponet.models.build import build_estimator

    reasons = {}
    for model, variant in (("beamsnet_v1", "I"), ("missbeamnet", "III"), ("deeponet", "I"), ("cnn_kf_aug", "I"),
                           ("deeponet_beam_gate", "I")):
        cfg = compose_cfg(f"model={model}", f"variant={variant}")
        reasons[model] = not_vectorizable(build_estimator(cfg))
    assert "Dropout" in reasons["beamsnet_v1"] and "own training loss" in reasons["missbeamnet"]
    assert reasons["deeponet"] is reasons["cnn_kf_aug"] is reasons["deeponet_beam_gate"] is None


def test_the_fallback_trains_the_seeds_one_after_another(run_cli, tmp_path):
    code, uri = run_cli("model=beamsnet_v1", "members=2", epochs=1)
    assert code == 0
    runs = runs_in(uri)
    assert [r.data.tags["seed"] for r in runs] == ["0", "1"]
    assert all(r.info.status == "FINISHED" and "members" not in r.data.tags for r in runs)
    # Each seed's best and last checkpoints in a folder of its own: one after another, they would replace each other.
    folders = {p.parent.name for p in (tmp_path / "outputs" / "checkpoints").glob("seed=*/*.ckpt")}
    assert folders == {"seed=0", "seed=1"}


@pytest.mark.parametrize(("study", "seed", "members", "expected"), [
    ("single", 0, 5, [0, 1, 2, 3, 4]),
    ("single", 7, 5, [7, 8, 9, 10, 11]),       # a single run: seeds beyond the study's are fine
    ("noise_resilient", 0, 5, [0, 1, 2, 3, 4]),  # a study's default: its one block
    ("noise_resilient", 3, 2, [3, 4]),         # seeds=5 members=2: jobs 0, 2, 4 ... (here the sweep's 3)
    ("noise_resilient", 4, 2, [4]),            # ... the last block ends at the study's last seed
    ("noise_resilient", 3, 1, [3]),            # members=1: one job per seed
])
def test_seed_blocks(study, seed, members, expected):
    cfg = OmegaConf.create({"study": study, "seed": seed, "members": members, "seeds": 5})
    assert seed_block(cfg) == expected


def test_a_vectorized_run_does_not_resume(run_cli, tmp_path, capsys):
    (tmp_path / "last.ckpt").write_bytes(b"")
    code, _ = run_cli("members=2", f"ckpt_path={tmp_path / 'last.ckpt'}")
    assert code == 2
    assert "members=2 with ckpt_path" in capsys.readouterr().err
