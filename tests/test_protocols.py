"""protocol=authors: the released notebooks' network, clock, loss, training and test beams, each as the
notebooks have it, and this project's protocol untouched by the switch."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from conftest import one_epoch_store
from hydra.utils import instantiate
from lightning.pytorch.callbacks import Callback
from mlflow.tracking import MlflowClient
from omegaconf import open_dict

from dvl_deeponet.data.akit import Trajectory
from dvl_deeponet.data.inputs import clock_origins
from dvl_deeponet.data.intervals import authors_intervals
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.models.deeponet import DeepONet
from dvl_deeponet.models.deeponet_authors import PATTERNS, AuthorsDeepONet
from dvl_deeponet.report.studies import protocols
from dvl_deeponet.training.build import build, build_callbacks
from dvl_deeponet.training.fit import fit
from dvl_deeponet.training.members import not_vectorizable

# The notebooks' printed parameter counts: I (root copy), II (3339588e) and III (eleven branches).
NOTEBOOK_PARAMETERS = {"I": 86_563, "II": 54_979, "III": 450_403}


def parameters(estimator) -> int:
    return sum(p.numel() for p in estimator.parameters())


@pytest.mark.parametrize("variant", ["I", "II", "III"])
def test_authors_protocol_builds_the_notebooks_network_clock_loss_and_training(compose_cfg, variant):
    cfg = compose_cfg("protocol=authors", f"variant={variant}")
    estimator = build_estimator(cfg)
    assert isinstance(estimator, AuthorsDeepONet) and estimator.own_loss
    assert parameters(estimator) == NOTEBOOK_PARAMETERS[variant]
    assert len(estimator.branches) == (len(PATTERNS) if variant == "III" else 1) == (11 if variant == "III" else 1)
    assert estimator.corrupt_p == (0.6 if variant == "III" else 0.0)
    assert cfg.data.clock == "global" and cfg.data.imu_interval == "authors"
    assert list(cfg.data.outage.subsets) == []  # III: all four beams in validation and test (the notebook)
    assert cfg.module.gradient_clip_norm == 5.0 and cfg.module.lr_scheduler.patience == 10
    assert cfg.model.optimizer.weight_decay == 1e-5
    assert cfg.model.optimizer.lr == (1e-4 if variant == "II" else 1e-3)
    assert cfg.trainer.max_epochs == (50 if variant == "II" else 100)
    cfg.ckpt_path = "/nowhere/last.ckpt"  # no Hydra job here: a checkpoint folder of its own
    callbacks = build_callbacks(cfg)
    assert callbacks["best"].monitor == "val/loss"
    assert (callbacks["early_stopping"].monitor, callbacks["early_stopping"].patience) == ("val/loss", 20)
    assert cfg.protocol == "authors"


def test_our_protocol_is_the_default_and_builds_the_plain_network(compose_cfg):
    cfg = compose_cfg()
    assert cfg.protocol == "ours" and type(build_estimator(cfg)) is DeepONet
    assert (cfg.data.clock, cfg.data.imu_interval, list(cfg.data.outage.subsets)) == (
        "local", "previous", ["train", "val", "test"])
    assert "early_stopping" not in cfg.callbacks and cfg.module.lr_scheduler is None


def test_every_switch_off_is_the_plain_network(compose_cfg):
    """AuthorsDeepONet with its switches off has DeepONet's layers, so an ablation moves one setting only."""
    cfg = compose_cfg("protocol=authors", "model.estimator.batch_norm=false", "model.estimator.silu=false",
                      "model.estimator.head_norm=false", "model.estimator.normalized_target=false")
    authors, plain = build_estimator(cfg), build_estimator(compose_cfg())
    shapes = [tuple(p.shape) for p in plain.parameters()]
    assert [tuple(p.shape) for p in authors.parameters()] == shapes
    assert not authors.own_loss or authors.loss({}) is None


def test_the_authors_loss_is_mse_of_standardized_velocity_plus_beam_mse(compose_cfg):
    cfg = compose_cfg("protocol=authors", "variant=I", "data.eval_batch_size=64")
    datamodule, module = build(cfg)
    estimator = module.estimator
    v = datamodule.samples["train"]["v"].double()
    assert torch.allclose(estimator.velocity_mean.double(), v.mean(0), atol=1e-6)
    assert torch.allclose(estimator.velocity_std.double(), v.std(0, correction=0), atol=1e-6)
    batch = next(iter(datamodule.val_dataloader()))
    estimator.eval()
    with torch.no_grad():
        terms, v_hat = module.losses(batch), estimator(batch)
    std = estimator.velocity_std
    expected_vel = torch.nn.functional.mse_loss(v_hat / std, batch["v"] / std)
    expected_beams = torch.nn.functional.mse_loss(v_hat @ module.beam_matrix.T, batch["y"])
    assert torch.isclose(terms["loss_vel_standardized"], expected_vel, rtol=1e-5)
    assert torch.isclose(terms["loss_beams"], expected_beams, rtol=1e-5)
    assert torch.isclose(terms["loss"], expected_vel + 0.1 * expected_beams, rtol=1e-5)


def test_the_global_clock_runs_through_the_trajectories_in_id_order(compose_cfg):
    datamodule, _ = build(compose_cfg("protocol=authors", "variant=II"))
    trajectories = datamodule.trajectories
    origins = clock_origins(trajectories, "global")
    assert origins == datamodule.origins and origins[1] == trajectories[1].t[0]
    for i in range(1, 13):
        t, following = trajectories[i].t, trajectories[i + 1].t
        end, start = t[-1] - origins[i], following[0] - origins[i + 1]
        assert start == pytest.approx(end + np.median(np.diff(t)), abs=1e-9)  # the next starts one dt later
    # The test trajectories 4 and 5 lie between the training trajectories 1 and 6 on the trunk's clock.
    tau = {i: datamodule.samples[s]["tau"][datamodule.samples[s]["traj"] == i] for s, ids in
           datamodule.split.items() for i in ids}
    assert tau[1].max() < tau[4].min() and tau[5].max() < tau[6].min()
    local = clock_origins(trajectories, "local")
    assert all(local[i] == trajectories[i].t[0] for i in trajectories)


def test_the_global_clock_needs_every_trajectory():
    traj = Trajectory(id=1, dvl=np.zeros((5, 4)), imu=np.zeros((1, 7)), gt=np.zeros((1, 10)))
    with pytest.raises(ConfigError, match="data.clock=global.*leaves out"):
        clock_origins({1: traj, 2: traj}, "global")


def test_the_authors_imu_interval_is_closed_left_and_k0_takes_the_first_interval():
    dvl_t = np.array([0.0, 1.0, 2.0, 3.0])
    imu_t = np.arange(0.0, 3.0001, 0.25)
    start, end = authors_intervals(dvl_t, imu_t)
    for k in range(1, 4):  # [t_{k-1}, t_k)
        assert list(imu_t[start[k]:end[k]]) == [t for t in imu_t if dvl_t[k - 1] <= t < dvl_t[k]]
    assert (start[0], end[0]) == (start[1], end[1])  # k = 0: [t_0, t_1), the rows 0 and 1 the same


def test_a_window_is_routed_to_its_patterns_branch_with_its_missing_beams_at_the_training_mean():
    net = AuthorsDeepONet(in_channels=10, window=2, pattern_branches=True, corrupt_p=0.6).eval()
    mask = torch.ones(len(PATTERNS), 2, 4)
    for j, missing in enumerate(PATTERNS):
        mask[j, -1, list(missing)] = 0
    batch = {"branch": torch.randn(len(PATTERNS), 2, 10), "tau": torch.randn(len(PATTERNS), 1), "mask": mask}
    x, index = net.route(batch)
    assert index.tolist() == list(range(len(PATTERNS)))
    assert torch.equal(x[..., :4], batch["branch"][..., :4] * mask)
    assert torch.equal(x[..., 4:], batch["branch"][..., 4:])
    one = net.branches[3](x[3:4])  # branch 3: beam 2 missing, alone
    z = net.branch(batch)
    assert torch.allclose(z[3:4], one, atol=1e-6)
    mask[0, -1, :3] = 0  # three beams missing: no branch serves it
    with pytest.raises(ValueError, match="fewer than two beams"):
        net.route(batch)


def test_training_corrupts_a_window_with_probability_p_and_evaluation_never():
    torch.manual_seed(0)
    net = AuthorsDeepONet(in_channels=10, window=2, pattern_branches=True, corrupt_p=0.6)
    n = 20_000
    batch = {"branch": torch.randn(n, 2, 10), "tau": torch.zeros(n, 1), "mask": torch.ones(n, 2, 4)}
    _, index = net.train().route(batch)
    assert abs(float((index > 0).float().mean()) - 0.6) < 0.02
    counts = torch.bincount(index[index > 0], minlength=len(PATTERNS))[1:].float()
    assert counts.min() / counts.max() > 0.85  # uniform over the ten patterns
    x, index = net.eval().route(batch)
    assert (index == 0).all() and torch.equal(x, batch["branch"])


def test_outages_only_in_the_subsets_named_and_the_same_noise(compose_cfg):
    full, _ = build(compose_cfg("variant=III", "data.outage.subsets=[val,test]"))
    ours, _ = build(compose_cfg("variant=III"))
    assert bool((full.samples["train"]["mask"] == 1).all())
    assert not bool((full.samples["test"]["mask"] == 1).all())
    assert torch.equal(full.samples["test"]["mask"], ours.samples["test"]["mask"])
    assert torch.equal(full.samples["train"]["y_full"], ours.samples["train"]["y_full"])  # noise first, masks second
    with pytest.raises(ConfigError, match="data.outage.subsets"):
        build(compose_cfg("variant=III", "data.outage.subsets=[tests]"))


class ValidationLosses(Callback):
    """The validation loss of every epoch, and the norm of the gradients at every optimizer step."""

    def __init__(self):
        self.losses, self.norms = [], []

    def on_validation_end(self, trainer, module) -> None:
        self.losses.append(float(trainer.callback_metrics["val/loss"]))

    def on_before_optimizer_step(self, trainer, module, optimizer) -> None:
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        self.norms.append(float(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads]))))


def test_the_scheduler_steps_on_the_validation_loss_and_gradients_are_clipped(compose_cfg):
    cfg = compose_cfg("protocol=authors", "variant=I", "trainer.max_epochs=3", "module.gradient_clip_norm=0.01")
    datamodule, module = build(cfg)
    seen = ValidationLosses()
    trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False, callbacks=[seen],
                          enable_progress_bar=False)
    fit(trainer, module, datamodule)
    scheduler = module.lr_schedulers()
    assert scheduler.last_epoch == 3 and scheduler.best == pytest.approx(min(seen.losses), rel=1e-6)
    assert seen.norms and max(seen.norms) <= 0.01 * (1 + 1e-4)
    assert "gradient_clip_norm" in not_vectorizable(module.estimator, module)


def test_a_global_clock_run_is_not_loaded_for_inference(compose_cfg):
    cfg = compose_cfg("protocol=authors", "variant=II")
    with open_dict(cfg):
        del cfg["hydra"]  # what a run logs: the resolved config without Hydra's node
    with pytest.raises(ConfigError, match="data.clock=global"):
        TrainedEstimator.from_config(cfg)


def load_rescore():
    """experiments/rescore.py as a module (experiments/ is no package)."""
    path = Path(__file__).parents[1] / "experiments" / "rescore.py"
    spec = importlib.util.spec_from_file_location("rescore", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rescoring_rebuilds_the_test_and_the_report_tables_read_it(akit_root, parse_cache, tmp_path, monkeypatch):
    """A 1-epoch run of each protocol (III) and LS: the rescoring rebuilds each run's own test score (it refuses
    otherwise), logs the other test beams and clocks into the run, and the protocols report's rows read them."""
    uri, ids, _ = one_epoch_store(akit_root, parse_cache, tmp_path, {
        "authors": ["protocol=authors", "variant=III", "study=protocols"],
        "ours": ["variant=III", "study=protocols"],
        "ls": ["model=ls", "study=protocols"],
    })
    monkeypatch.setattr(sys, "argv", ["rescore.py", "--study", "protocols", "--protocol", "authors", "--store", uri,
                                      "--out", str(tmp_path / "rescore.csv")])
    monkeypatch.setenv("DVL_DEEPONET_DATA", str(akit_root))
    load_rescore().main()
    table = pd.read_csv(tmp_path / "rescore.csv")
    assert table["run_id"].tolist() == [ids["authors"]]
    run = MlflowClient(uri).get_run(ids["authors"]).data.metrics
    assert run["rescore/test_full_beams/vrmse"] == pytest.approx(run["test/vrmse"], abs=1e-5)  # its own test
    assert run["rescore/test_outages/vrmse"] != pytest.approx(run["test/vrmse"], abs=1e-4)
    assert {"rescore/local_clock/vrmse", "rescore/constant_clock/vrmse"} <= set(run)
    mlflow.set_tracking_uri(uri)
    runs = mlflow.search_runs(search_all_experiments=True, filter_string="tags.study = 'protocols'")
    rows = protocols.rows_table(protocols.frame(runs)).set_index("Row")
    full, outages = (rows.loc[r] for r in rows.index if r.startswith("Table 6"))
    assert full["Authors' protocol"] == f"{run['test/vrmse']:.3f} (1)"
    assert outages["Authors' protocol"] == f"{run['rescore/test_outages/vrmse']:.3f} (1)"
    ours = MlflowClient(uri).get_run(ids["ours"]).data.metrics
    assert outages["This project's protocol"] == f"{ours['test/vrmse']:.3f} (1)"
    leakage = protocols.leakage_table(protocols.frame(runs))
    assert leakage["Protocol"].tolist() == ["authors"]
