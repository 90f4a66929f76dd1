"""The velocity covariance through every deployment path of a loaded run: predict's CSV, the model-input table, the
stream, the MLflow model, TorchScript and ONNX give what `estimator.estimate` gives on the same batch, and a
covariance that is not one is refused with one line naming the epoch.

Most tests train nothing: LS and the Kalman filter need no weights, and a recalibration scale set by hand (what a
run fits on validation, fitted state) shows that each path applies it. The MLflow ones read the session's canonical
store, whose LS run was recalibrated by its own run.
"""

from __future__ import annotations

import json
from itertools import islice

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from conftest import subset
from omegaconf import open_dict

from dvl_deeponet import predict
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.batch import branch_dim
from dvl_deeponet.data.inputs import Normalizer
from dvl_deeponet.errors import InputError
from dvl_deeponet.inference.export import export, onnx_outputs, onnx_session
from dvl_deeponet.inference.loading import TrainedEstimator, identity_normalizer, resolved
from dvl_deeponet.mlflow_model import load_model, signature
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.models.least_squares import LeastSquares
from dvl_deeponet.scoring.predictions import COV, PRED, covariance_matrices

TRAJECTORY = 4  # a test trajectory of split S1, the canonical store's
SCALE = 2.5  # a recalibration c (P -> c P) unlike the initial 1: a path that skipped it would be off by 150 %
# Covariances are ~1e-3 (m/s)^2 (sigma = 0.042 m/s): 1e-6 relative, and 1e-9 (m/s)^2 absolute for the off-diagonal
# entries that are 0 up to rounding.
COV_TOL = dict(rtol=1e-6, atol=1e-9)
STREAMED = 40  # epochs fed to the stream: the padded first window and full ones after it
BAD_EPOCH = 7  # the epoch whose covariance NotPositive spoils


def run_config(compose_cfg, *overrides: str):
    """A run's config (Hydra's own node removed, interpolations resolved), as a run logs it."""
    cfg = compose_cfg(*overrides)
    with open_dict(cfg):
        del cfg.hydra
    return resolved(cfg)


def model_based(compose_cfg, model: str) -> TrainedEstimator:
    """LS or the Kalman filter from its config alone, its covariance recalibrated by SCALE."""
    trained = TrainedEstimator.from_config(run_config(compose_cfg, f"model={model}"))
    assert trained.reports_covariance and trained.estimator.calibrated
    trained.estimator.covariance_scale.fill_(SCALE)
    return trained


@pytest.fixture(scope="module")
def traj(akit_root, parse_cache):
    return load_trajectory(akit_root, TRAJECTORY, parse_cache)


def reference(trained: TrainedEstimator, traj) -> tuple[np.ndarray, np.ndarray]:
    """v_hat (N, 3) and P (N, 3, 3) of `estimator.estimate` on the trajectory's batch of every epoch."""
    with torch.inference_mode():
        v, P = trained.estimator.estimate(trained.batch(trained.epoch_inputs(traj)))
    return v.numpy(), P.double().numpy()


@pytest.mark.parametrize("model", ["ls", "kf"])
def test_predict_and_the_table_give_the_estimators_covariance(compose_cfg, traj, model):
    trained = model_based(compose_cfg, model)
    v, P = reference(trained, traj)
    frame = predict.predict(trained, [traj])  # the predict command's frame, which it writes as the CSV
    assert list(frame.columns[-6:]) == COV
    np.testing.assert_allclose(covariance_matrices(frame), P, **COV_TOL)
    np.testing.assert_allclose(frame[PRED].to_numpy(), v, rtol=0, atol=1e-6)
    unscaled = trained.estimator.velocity_covariance(trained.batch(trained.epoch_inputs(traj)))[1].double().numpy()
    np.testing.assert_allclose(covariance_matrices(frame), SCALE * unscaled, **COV_TOL)  # the recalibration applied
    table = trained.predict_table(trained.model_input(traj))  # the MLflow model's predict
    assert list(table.columns) == ["trajectory", "t", *PRED, *COV]
    np.testing.assert_allclose(covariance_matrices(table), P, **COV_TOL)


def test_without_a_covariance_there_are_no_covariance_columns(compose_cfg, traj):
    cfg = run_config(compose_cfg, "variant=II")  # DeepONet, initial weights: it reports no covariance
    trained = TrainedEstimator(build_estimator(cfg), Normalizer(np.zeros(4), np.ones(4), 300.0, 170.0), cfg)
    assert not trained.reports_covariance
    assert not set(COV) & set(trained.predict_trajectory(traj).columns)
    assert list(trained.predict_table(trained.model_input(traj)).columns) == ["trajectory", "t", *PRED]
    assert signature(trained, False).outputs.input_names() == ["trajectory", "t", *PRED]
    stream = trained.stream()
    assert all(stream.estimate(*epoch).covariance is None for epoch in islice(trained.replay(traj), 3))


@pytest.mark.parametrize("model", ["ls", "kf"])
def test_stream_estimate_gives_the_estimators_covariance(compose_cfg, traj, model):
    trained = model_based(compose_cfg, model)
    v, P = reference(trained, traj)
    stream, stepped = trained.stream(), trained.stream()
    got = []
    for epoch in islice(trained.replay(traj), STREAMED):
        answer = stream.estimate(*epoch)
        assert answer.fallback == "" and answer.covariance.shape == (3, 3)
        np.testing.assert_array_equal(stepped.step(*epoch), answer.velocity)  # step is estimate's velocity
        got.append(answer)
    np.testing.assert_allclose(np.array([a.covariance for a in got]), P[:STREAMED], **COV_TOL)
    np.testing.assert_allclose(np.array([a.velocity for a in got]), v[:STREAMED], rtol=0, atol=1e-6)


@pytest.mark.parametrize("model", ["ls", "kf"])
def test_torchscript_gives_the_covariance_as_its_second_output(compose_cfg, traj, model, tmp_path):
    trained = model_based(compose_cfg, model)
    _, P = reference(trained, traj)
    paths = export(trained, tmp_path, formats=("torchscript",))  # neither has an ONNX export (linalg ops)
    output = json.loads(paths["signature"].read_text())["output"]
    assert list(output) == ["v", "covariance"] and output["covariance"]["shape"] == [1, 3, 3]
    scripted, stream = torch.jit.load(str(paths["torchscript"])), trained.stream()
    covariances = []
    for epoch in islice(trained.replay(traj), STREAMED):
        window = stream.push(*epoch)
        v, cov = scripted(*(torch.from_numpy(window[k]) for k in ("beams", "mask", "imu", "t", "imu_raw")))
        assert v.shape == (1, 3)
        covariances.append(cov[0].double().numpy())
    np.testing.assert_allclose(np.array(covariances), P[:STREAMED], **COV_TOL)


def test_onnx_gives_the_covariance_of_a_variance_head(compose_cfg, traj, tmp_path):
    cfg = run_config(compose_cfg, "variant=II", "uncertainty=head")  # DeepONet and its head, initial weights
    torch.manual_seed(0)
    trained = TrainedEstimator(build_estimator(cfg), Normalizer(np.zeros(4), np.ones(4), 300.0, 170.0), cfg)
    trained.estimator.covariance_scale.fill_(SCALE)
    _, P = reference(trained, traj)
    paths = export(trained, tmp_path)  # both formats, each round trip checked on velocity and covariance
    session, stream = onnx_session(paths["onnx"]), trained.stream()
    assert [o.name for o in session.get_outputs()] == ["v", "covariance"]
    covariances = [onnx_outputs(session, stream.push(*epoch))["covariance"][0]
                   for epoch in islice(trained.replay(traj), STREAMED)]
    np.testing.assert_allclose(np.array(covariances, dtype=np.float64), P[:STREAMED], **COV_TOL)


class NotPositive(LeastSquares):
    """LS whose covariance has a negative diagonal at epoch BAD_EPOCH of a whole trajectory's batch (and at every
    epoch of a batch of one window, the stream's)."""

    def velocity_covariance(self, batch):
        v, P = super().velocity_covariance(batch)
        P = P.clone()
        P[min(BAD_EPOCH, len(P) - 1), 0, 0] = -1e-3
        return v, P


def test_a_covariance_that_is_not_one_is_refused_naming_the_epoch(compose_cfg, traj):
    cfg = run_config(compose_cfg, "model=ls")
    estimator = NotPositive(cfg.data.beam_angle_deg, list(cfg.data.azimuths_deg), cfg.data.noise.sigma)
    trained = TrainedEstimator(estimator, identity_normalizer(branch_dim(cfg.variant.use_imu)), cfg)
    cases = [(lambda: trained.predict_trajectory(traj), f"trajectory {TRAJECTORY}, DVL epoch {BAD_EPOCH}: "),
             (lambda: trained.predict_table(trained.model_input(traj)), f"model input: row {BAD_EPOCH}: "),
             (lambda: trained.stream().estimate(*next(trained.replay(traj))), "t=")]
    for call, where in cases:
        with pytest.raises(InputError) as err:
            call()
        message = str(err.value)
        assert message.startswith(f"{where}") and "\n" not in message, message
        assert "covariance" in message and "-0.001" in message and "positive-definite" in message


def test_a_non_finite_covariance_is_refused(compose_cfg, traj, monkeypatch):
    trained = model_based(compose_cfg, "ls")
    monkeypatch.setattr(trained.estimator, "covariance_scale", torch.tensor(float("inf"), dtype=torch.float64))
    with pytest.raises(InputError, match=rf"^trajectory {TRAJECTORY}, DVL epoch 0: covariance: .*inf"):
        trained.predict_trajectory(traj)


# --- a run's own numbers: the canonical store's LS run, recalibrated on validation by its run ------------------

@pytest.fixture(scope="module")
def ls_run(canonical_store):
    uri, ids, _ = subset(canonical_store, ["ls"])
    return uri, ids["ls"]


def test_a_loaded_run_gives_its_test_predictions_covariance(ls_run, traj, tmp_path, monkeypatch):
    uri, run_id = ls_run
    monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    logged = pd.read_csv(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path="test_predictions.csv",
                                                             tracking_uri=uri, dst_path=str(tmp_path)))
    trained = TrainedEstimator.from_run(run_id, uri)
    assert float(trained.estimator.covariance_scale) != 1.0  # the run's recalibration, from its checkpoint
    _, P = reference(trained, traj)
    run = logged[logged.trajectory == TRAJECTORY]
    frame = predict.predict(trained, [traj]).iloc[trained.eval_from:]
    np.testing.assert_allclose(covariance_matrices(frame), covariance_matrices(run), **COV_TOL)
    np.testing.assert_allclose(covariance_matrices(frame), P[trained.eval_from:], **COV_TOL)
    model = load_model(f"runs:/{run_id}/model", uri)  # the pyfunc model, its files checked, nothing executed
    assert model.metadata.signature.outputs.input_names() == ["trajectory", "t", *PRED, *COV]
    out = model.predict(trained.model_input(traj))
    np.testing.assert_allclose(covariance_matrices(out), P, **COV_TOL)
