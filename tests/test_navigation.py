"""The drift score (scoring/navigation.py), its shared draws, the drift loss and calibrated LS."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import call_main
from helpers import runs_in
from test_datamodule import S1, datamodule
from test_drift import still_gt

from dvl_deeponet.data.inputs import TensorBatches
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.models.least_squares import CalibratedLeastSquares, LeastSquares, fit_beam_errors
from dvl_deeponet.physics import beam_matrix
from dvl_deeponet.scoring.navigation import (
    DRAW_COLUMNS,
    LS,
    POSITION_COV,
    ensemble_draws,
    navigation_metrics,
    navigation_table,
    position_matrices,
    with_drift,
)
from dvl_deeponet.scoring.predictions import COV, PRED, TRUE, covariance_columns
from dvl_deeponet.training.module import displacement_loss, velocity_loss


def frame_of(t, v, v_hat, v_ls, traj=1, subset="test", draw=0) -> pd.DataFrame:
    """One subset's draw as navigation.draw_predictions lays it out, before the drift columns."""
    frame = pd.DataFrame({"subset": subset, "draw": draw, "trajectory": traj, "t": t})
    for columns, values in ((TRUE, v), (PRED, v_hat), (LS, v_ls)):
        frame[columns] = values
    return frame


@pytest.mark.parametrize(("yaw", "axis"), [(0.0, 0), (np.pi / 2, 1)])
def test_a_constant_velocity_error_integrates_to_its_displacement(yaw, axis):
    """0.02 m/s forward for 200 s is 4 m north (yaw 0) or east (yaw 90°); LS's 0.01 m/s is 2 m, the ratio 2."""
    t = 19.0 + np.arange(201) * 1.0
    v = np.tile([1.2, 0.0, 0.1], (len(t), 1))
    gt = still_gt(t, v_ned=(1.2, 0.0, 0.0), yaw=yaw)
    draws = with_drift(frame_of(t, v, v + [0.02, 0, 0], v + [0.01, 0, 0]), {1: gt})
    np.testing.assert_allclose(draws[["drift_n", "drift_e"]].iloc[-1].to_numpy()[axis], 4.0, atol=1e-9)
    table = navigation_table(draws)
    row = table.loc[("test", 1)]
    assert row["drift_final_m"] == pytest.approx(4.0) and row["ls_drift_final_m"] == pytest.approx(2.0)
    assert row["drift_max_m"] == pytest.approx(4.0) and row["distance_m"] == pytest.approx(240.0)
    assert row["drift_ratio"] == pytest.approx(2.0) and row["drift_pct"] == pytest.approx(100 * 4.0 / 240.0)
    assert row["vrmse"] == pytest.approx(0.02) and row["ls_vrmse"] == pytest.approx(0.01)


def test_drift_over_draws_is_the_mean_of_each_draws_drift():
    """Two draws whose errors are 1 and 3 cm/s: the score's final drift is their mean, 2 m over 100 s."""
    t = np.arange(101) * 1.0
    v = np.tile([1.0, 0.0, 0.0], (len(t), 1))
    gt = still_gt(t)
    draws = pd.concat([with_drift(frame_of(t, v, v + [e, 0, 0], v + [0.01, 0, 0], draw=d), {1: gt})
                       for d, e in enumerate((0.01, 0.03))])
    table = navigation_table(draws)
    assert table.loc[("test", 1), "drift_final_m"] == pytest.approx(2.0)
    assert table.loc[("test", 1), "drift_ratio"] == pytest.approx(2.0)
    metrics = navigation_metrics(table, draws)
    assert metrics["test/nav/drift_ratio"] == pytest.approx(2.0)
    assert metrics["test/nav/vrmse"] == pytest.approx(np.sqrt((0.01**2 + 0.03**2) / 2))


def test_an_ensembles_drift_is_the_drift_of_its_mean_prediction():
    rng = np.random.default_rng(0)
    t = np.arange(60) * 1.0
    v = np.tile([1.0, 0.2, 0.0], (len(t), 1))
    gt = still_gt(t, yaw=0.3)
    members = [with_drift(frame_of(t, v, v + rng.normal(0, 0.05, v.shape), v + 0.01), {1: gt}) for _ in range(3)]
    mean = np.mean([m[PRED].to_numpy() for m in members], axis=0)
    direct = navigation_table(with_drift(frame_of(t, v, mean, v + 0.01), {1: gt}))
    pd.testing.assert_frame_equal(navigation_table(ensemble_draws(members)), direct)
    other = members[1].assign(v_ls_x=members[1]["v_ls_x"] + 0.1)  # another noise draw: not the same LS
    with pytest.raises(ValueError, match="differ"):
        ensemble_draws([members[0], other])


def test_an_ensembles_position_covariance_is_its_members_mixture():
    """Members with covariances: the ensemble's Cov(d_k) is their mean Cov(d_k) plus the spread of their d_k about
    the mean, so its ellipse holds what they disagree on, and its consistency is scored."""
    rng = np.random.default_rng(1)
    t = np.arange(80) * 1.0
    v = np.tile([1.0, 0.2, 0.0], (len(t), 1))
    gt = still_gt(t, yaw=0.3)
    members = []
    for sigma, bias in ((0.02, 0.03), (0.04, -0.02), (0.03, 0.0)):
        frame = frame_of(t, v, v + bias + rng.normal(0, sigma, v.shape), v + 0.01)
        P = np.tile(np.diag([sigma**2, sigma**2, (sigma / 4) ** 2]), (len(t), 1, 1))
        members.append(with_drift(frame.assign(**covariance_columns(P)), {1: gt}, rho=0.5))
    ensemble = ensemble_draws(members)
    d = np.stack([m[["drift_n", "drift_e"]].to_numpy() for m in members])
    spread = d - d.mean(0)
    expected = np.mean([position_matrices(m) for m in members], 0) + np.einsum("nki,nkj->kij", spread, spread) / 3
    np.testing.assert_allclose(position_matrices(ensemble), expected, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(position_matrices(ensemble)[1:]) > np.linalg.eigvalsh(
        np.mean([position_matrices(m) for m in members], 0)[1:]) - 1e-15)  # never tighter than the members' mean
    assert "consistency" in navigation_table(ensemble)
    assert "test/nav/consistency" in navigation_metrics(navigation_table(ensemble), ensemble)


def test_every_estimator_scores_the_same_draws(akit_root, parse_cache):
    """The draws depend on (noise seed, trajectory, d) alone: another window or variant sees the same beams y~ at the
    same epochs; draws differ from each other and from the run's own test noise; the outages are redrawn too."""
    a = datamodule(akit_root, parse_cache, window=2)
    b = datamodule(akit_root, parse_cache, window=20, use_imu=False)
    c = datamodule(akit_root, parse_cache, partial_beams=True)
    for subset in ("val", "test"):
        first = [dm.draw_samples(subset, 0) for dm in (a, b, c)]
        for draw in first[1:]:
            torch.testing.assert_close(draw["y_full"], first[0]["y_full"])
            torch.testing.assert_close(draw["t"], first[0]["t"])
        assert not torch.equal(a.draw_samples(subset, 1)["y_full"], first[0]["y_full"])
        assert not torch.equal(a.samples[subset]["y_full"], first[0]["y_full"])
        assert (first[2]["mask"] == 0).any()
        assert not torch.equal(c.draw_samples(subset, 1)["mask"], first[2]["mask"])


def test_training_batches_hold_runs_of_consecutive_epochs(akit_root, parse_cache):
    """data.chunk=16: each mini-batch is whole runs of 16 consecutive epochs of one trajectory, with R_k and dt_k."""
    dm = datamodule(akit_root, parse_cache, chunk=16, batch_size=64)
    batches = list(dm.train_dataloader())
    assert len(batches) == len(dm.train_dataloader())
    for batch in batches:
        assert len(batch["v"]) % 16 == 0
        runs = batch["t"].reshape(-1, 16)
        assert torch.all(torch.diff(runs, dim=1) > 0.9) and torch.all(torch.diff(runs, dim=1) < 1.1)
        assert torch.all(batch["traj"].reshape(-1, 16) == batch["traj"].reshape(-1, 16)[:, :1])
        rotation = batch["rotation"].double()
        torch.testing.assert_close(rotation @ rotation.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand_as(
            rotation), atol=1e-5, rtol=0)
    order = torch.cat([b["t"] for b in batches])
    assert len(order) > 0.95 * len(dm.samples["train"]["v"])  # only each trajectory's rest (< 16) is left out
    plain = TensorBatches(lambda _: dm.samples["train"], 64, shuffle=True)
    assert "rotation" not in next(iter(datamodule(akit_root, parse_cache).train_dataloader()))
    assert len(plain) == -(-len(dm.samples["train"]["v"]) // 64)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"chunk": 48}, "data.chunk=48: expected a divisor of data.batch_size=128"),
    ({"chunk": 0}, "data.chunk=0"),
    ({"drift_draws": -1}, "data.drift_draws=-1"),
])
def test_bad_navigation_settings_are_named(kwargs, message):
    from dvl_deeponet.data.datamodule import AkitDataModule

    with pytest.raises(ConfigError, match=message):
        AkitDataModule(split=S1, **kwargs)


def test_the_displacement_loss_counts_a_persistent_error_chunk_times():
    """A constant error e over runs of L epochs: L |e|^2 dt^2; white errors: about L_vel dt^2."""
    rotation = torch.eye(3).expand(64, 3, 3)
    v = torch.zeros(64, 3)
    constant = torch.full((64, 3), 0.01)
    dt = torch.ones(64)
    assert displacement_loss(constant, v, rotation, dt, 16).item() == pytest.approx(16 * 3 * 0.01**2, rel=1e-5)
    white = torch.randn(64_000, 3, generator=torch.Generator().manual_seed(0)) * 0.05
    loss = displacement_loss(white, torch.zeros_like(white), torch.eye(3).expand(64_000, 3, 3), torch.ones(64_000), 16)
    assert loss.item() == pytest.approx(velocity_loss(white, torch.zeros_like(white)).item(), rel=0.05)


def test_the_drift_loss_needs_runs_of_epochs(compose_cfg):
    from dvl_deeponet.config.checks import check_config

    with pytest.raises(ConfigError, match="module.lambda_drift=1.0 with data.chunk=1"):
        check_config(compose_cfg("module.lambda_drift=1.0"))
    with pytest.raises(ConfigError, match="module.lambda_drift=-1"):
        check_config(compose_cfg("module.lambda_drift=-1.0", "data.chunk=16"))


def test_calibrated_ls_recovers_the_beam_errors_and_removes_them():
    H = beam_matrix(20.0, [45.0, 135.0, 225.0, 315.0]).double()
    g = torch.Generator().manual_seed(0)
    spread = torch.tensor([0.6, 0.3, 0.1], dtype=torch.float64)
    v = torch.randn(20_000, 3, generator=g, dtype=torch.float64) * spread + torch.tensor([1.2, 0.0, 0.1]).double()
    y = 1.007 * v @ H.T + 0.001 + 0.042 * torch.randn(20_000, 4, generator=g, dtype=torch.float64)
    batch = {"y": y.float(), "v": v.float(), "mask": torch.ones(20_000, 2, 4)}
    scale, bias, _ = fit_beam_errors([batch], H)
    assert scale == pytest.approx(1.007, abs=1e-3) and bias == pytest.approx(0.001, abs=5e-4)
    calibrated, plain = CalibratedLeastSquares(), LeastSquares()
    calibrated.tune([], [batch])
    mean_error = (calibrated(batch).double() - v).mean(0)
    assert mean_error.abs().max() < 1e-3  # plain LS: 0.007 x 1.2 m/s forward
    assert (plain(batch).double() - v).mean(0)[0] == pytest.approx(0.0084, abs=1e-3)
    state = calibrated.state_dict()
    fresh = CalibratedLeastSquares()
    fresh.load_state_dict(state)
    torch.testing.assert_close(fresh(batch), calibrated(batch))


def test_a_run_logs_its_drift_score_and_draws(akit_root, parse_cache, tmp_path):
    """A real LS run logs <subset>/nav/* (LS against itself: ratio 1), the draws artifact and its table; 0 draws:
    none."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"

    def run(*overrides):
        return call_main(["dvl_deeponet.run", f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                          f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp_path}/out{len(overrides)}",
                          "trainer.enable_progress_bar=false", "model=ls", "data.drift_draws=2", *overrides])

    assert run() == 0 and run("data.drift_draws=0") == 0
    scored, unscored = sorted(runs_in(uri), key=lambda r: "data.drift_draws=0" in r.info.run_name)
    metrics = scored.data.metrics
    for subset in ("val", "test"):
        assert metrics[f"{subset}/nav/drift_ratio"] == pytest.approx(1.0, abs=1e-5)
        assert metrics[f"{subset}/nav/vrmse"] == pytest.approx(metrics[f"{subset}/nav/ls_vrmse"], rel=1e-5)
        assert 0.5 < metrics[f"{subset}/nav/drift_final_m"] < 10.0
    assert not [k for k in unscored.data.metrics if "/nav/" in k]
    import mlflow

    local = mlflow.artifacts.download_artifacts(run_id=scored.info.run_id, dst_path=str(tmp_path / "a"),
                                                tracking_uri=uri)
    draws = pd.read_csv(f"{local}/drift_draws.csv.gz")
    # LS reports a covariance: its entries and the drift's covariance follow the draw columns
    assert list(draws.columns) == [*DRAW_COLUMNS, *COV, *POSITION_COV] and sorted(draws["draw"].unique()) == [0, 1]
    assert set(draws["trajectory"]) == set(S1["val"] + S1["test"])
    table = navigation_table(draws)
    assert metrics["test/nav/drift_final_m"] == pytest.approx(table.loc["test", "drift_final_m"].mean(), rel=1e-5)


def test_the_drift_loss_and_the_anchor_train_end_to_end(akit_root, parse_cache, tmp_path):
    """Two seeds as one vectorized model with the drift loss logged; an anchored CNN tunes its span on the validation
    draws and tests with it (short trainings)."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"

    def run(model, *overrides):
        return call_main(["dvl_deeponet.run", f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                          f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp_path}/{model}", f"model={model}",
                          "trainer.enable_progress_bar=false", "trainer.max_epochs=2", "data.drift_draws=1",
                          *overrides])

    assert run("cnn_kf_aug_drift", "members=2") == 0
    assert run("cnn_kf_aug_anchored", "model.anchor.spans=[1,3,11]") == 0
    runs = runs_in(uri)
    drift = [r for r in runs if r.data.tags["model"] == "cnn-kf-aug-drift"]
    assert len(drift) == 2 and all(r.data.metrics["train/loss_drift"] > 0 for r in drift)
    [anchored] = [r for r in runs if r.data.tags["model"] == "cnn-kf-aug-anchored"]
    assert int(anchored.data.tags["anchor_span"]) in (0, 1, 3, 11)
    assert float(anchored.data.tags["anchor_val_ls_drift_m"]) > 0 and anchored.info.status == "FINISHED"
