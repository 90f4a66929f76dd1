"""The filter gate: a learned estimate kept within k sigma of the Kalman filter's posterior, k chosen on validation."""

from __future__ import annotations

import math

import mlflow
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf, open_dict

from dvl_deeponet.data.datamodule import AkitDataModule
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.models.base import Estimator
from dvl_deeponet.models.kalman import KalmanFilter
from dvl_deeponet.models.safeguard import FilterGate, gated, imu_features, mahalanobis
from dvl_deeponet.physics import beam_matrix, least_squares
from tests.helpers import assert_clean_failure, assert_reloads_its_test_predictions, only_run

S1 = {"train": [1, 6, 7, 8, 9, 10, 11, 12, 13], "val": [2, 3], "test": [4, 5]}


class Fixed(Estimator):
    """A stand-in network: the true velocity plus a fixed offset (zero: an oracle)."""

    def __init__(self, offset: float):
        super().__init__()
        self.offset = torch.nn.Parameter(torch.tensor(offset))

    def forward(self, batch):
        return batch["v"] + self.offset


def test_gate_keeps_the_inside_and_moves_the_outside_onto_the_ellipsoid():
    g = torch.Generator().manual_seed(0)
    A = torch.randn(64, 3, 3, generator=g, dtype=torch.float64)
    P = A @ A.transpose(1, 2) + 0.1 * torch.eye(3, dtype=torch.float64)
    v_f, v_net = torch.randn(64, 3, generator=g, dtype=torch.float64), torch.randn(64, 3, generator=g,
                                                                                 dtype=torch.float64)
    d = v_net - v_f
    m = torch.linalg.solve(P, d[..., None]).squeeze(-1).mul(d).sum(-1).sqrt()
    k = float(m.median())
    out = gated(v_net, v_f, P, k)
    inside = m <= k
    torch.testing.assert_close(out[inside], v_net[inside])
    moved = out[~inside] - v_f[~inside]
    m_moved = torch.linalg.solve(P[~inside], moved[..., None]).squeeze(-1).mul(moved).sum(-1).sqrt()
    torch.testing.assert_close(m_moved, torch.full_like(m_moved, k))  # on the k-sigma ellipsoid
    cosine = torch.nn.functional.cosine_similarity(moved, d[~inside])
    torch.testing.assert_close(cosine, torch.ones_like(cosine))  # along the network's direction
    torch.testing.assert_close(gated(v_net, v_f, P, 0.0), v_f)
    torch.testing.assert_close(gated(v_net, v_f, P, math.inf), v_net)


@pytest.fixture(scope="module")
def s1(akit_root, tmp_path_factory):
    dm = AkitDataModule(split=S1, root=str(akit_root), cache_dir=str(tmp_path_factory.mktemp("cache")), window=10)
    dm.setup()
    return dm


@pytest.fixture(scope="module")
def validation(s1):
    return list(s1.val_dataloader())


@pytest.fixture(scope="module")
def training(s1):
    return list(s1.train_dataloader())


def vrmse(estimator, batches) -> float:
    with torch.no_grad():
        sq = sum((estimator(b).double() - b["v"].double()).pow(2).sum().item() for b in batches)
    return math.sqrt(sq / sum(len(b["v"]) for b in batches))


def test_validation_opens_the_gate_for_a_good_network_and_closes_it_for_a_bad_one(validation):
    good = FilterGate(Fixed(0.0), KalmanFilter(grid=[0.02, 0.05, 0.1]))
    assert good.k is None and vrmse(good, validation) == pytest.approx(0.0, abs=1e-6)  # open while training
    good.tune_trained(validation)
    assert good.k >= 5 and good.validation_vrmse < 1e-6  # the oracle is inside every wide ellipsoid

    bad = FilterGate(Fixed(0.5), KalmanFilter(grid=[0.02, 0.05, 0.1]))
    chosen = bad.tune_trained(validation).choice
    kf = KalmanFilter(process_noise=chosen["filter.process_noise"])
    assert chosen["k"] <= 1.0
    assert bad.validation_vrmse == pytest.approx(vrmse(bad, validation), rel=1e-6)  # what tune scored, forward gives
    assert bad.validation_vrmse <= vrmse(kf, validation) + 1e-9  # k = 0 (the filter) is in the grid
    assert bad.tuning_scores[(None, 0.0)] == pytest.approx(vrmse(kf, validation), rel=1e-6)
    assert bad.tuning_scores[(None, math.inf)] == pytest.approx(0.5 * math.sqrt(3), rel=1e-4)  # the network alone


class WrongOutside(Estimator):
    """A stand-in network that is exact on training-like IMU inputs and 1 m/s off beyond `threshold`."""

    def __init__(self, mean, precision, threshold):
        super().__init__()
        self.scale = torch.nn.Parameter(torch.tensor(1.0))
        self.mean, self.precision, self.threshold = mean, precision, threshold

    def forward(self, batch):
        far = mahalanobis(imu_features(batch), self.mean, self.precision) > self.threshold
        return batch["v"] + self.scale * far[:, None].to(batch["v"].dtype)


def test_the_input_guard_hands_unfamiliar_imu_inputs_to_the_filter(validation, training):
    probe = FilterGate(Fixed(0.0), KalmanFilter())
    mean, precision, distances = probe.training_distances(training)
    threshold = float(torch.quantile(distances, 0.95))
    far = torch.cat([mahalanobis(imu_features(b), mean, precision) > threshold for b in validation])
    assert 0 < far.float().mean() < 0.5  # the validation trajectories hold some epochs unlike training
    gate = FilterGate(WrongOutside(mean, precision, threshold), KalmanFilter(grid=[0.02, 0.05, 0.1]),
                      guard_grid=[None, 1.0, 0.99, 0.95])
    chosen = gate.tune_trained(validation, training).choice
    assert chosen["guard_quantile"] == 0.95 and chosen["guard_threshold"] == pytest.approx(threshold)
    assert gate.validation_vrmse < min(v for (q, _), v in gate.tuning_scores.items() if q is None)
    out = torch.cat([gate(b) for b in validation])
    kf = KalmanFilter(process_noise=chosen["filter.process_noise"])
    torch.testing.assert_close(out[far], torch.cat([kf(b) for b in validation])[far])  # the filter where unfamiliar
    again = FilterGate(WrongOutside(mean, precision, threshold), KalmanFilter(process_noise=chosen[
        "filter.process_noise"]), **{k: v for k, v in chosen.items() if k != "filter.process_noise"})
    torch.testing.assert_close(torch.cat([again(b) for b in validation]), out)  # the recorded choice rebuilds it


def test_a_dvl_only_branch_has_no_guard(akit_root, tmp_path):
    dm = AkitDataModule(split=S1, root=str(akit_root), cache_dir=str(tmp_path), use_imu=False)
    dm.setup()
    gate = FilterGate(Fixed(0.0), KalmanFilter(grid=[0.05]), guard_grid=[None, 0.95])
    assert gate.training_distances(dm.train_dataloader()) is None
    assert gate.tune_trained(list(dm.val_dataloader()), dm.train_dataloader()).choice["guard_quantile"] is None


@pytest.mark.parametrize("safeguard", ["gate", "beam_gate"])
def test_gated_models_are_their_model_with_the_safeguard(compose_cfg, safeguard):
    for model in ("deeponet", "cnn_kf_aug"):
        a, b = compose_cfg(f"model={model}_{safeguard}"), compose_cfg(f"model={model}", f"safeguard={safeguard}")
        assert a.model.name == b.model.name + "-" + safeguard.replace("_", "-")
        for cfg in (a, b):
            with open_dict(cfg):
                del cfg.hydra  # which overrides were given
                for key in ("name", "display", "order"):  # a row of its own in the report (runspec)
                    del cfg.model[key]
        assert OmegaConf.to_yaml(a) == OmegaConf.to_yaml(b)


def test_the_beam_reference_is_least_squares_of_the_current_epoch(validation):
    gate = FilterGate(Fixed(0.0), KalmanFilter(sigma=0.042), reference="beams")
    batch = validation[0]
    v_ref, P = gate.posterior(batch)
    H = beam_matrix().double()
    four = batch["mask"][:, -1].sum(1) == 4
    ls = least_squares(batch["beams"][:, -1].double(), H)
    torch.testing.assert_close(v_ref[four], ls[four], atol=5e-4, rtol=0)  # up to the weak prior
    torch.testing.assert_close(P[four], (0.042**2 * torch.linalg.inv(H.T @ H)).expand(int(four.sum()), 3, 3),
                               atol=1e-6, rtol=1e-3)  # sigma^2 (H^T H)^-1, up to the weak prior


def test_bad_gate_settings_are_refused():
    with pytest.raises(ValueError, match="must be >= 0"):
        FilterGate(Fixed(0.0), KalmanFilter(), grid=[-1.0, 2.0])
    with pytest.raises(ValueError, match="must be >= 0"):
        FilterGate(Fixed(0.0), KalmanFilter(), k=float("nan"))
    with pytest.raises(ValueError, match="reference='ls': expected one of filter, beams"):
        FilterGate(Fixed(0.0), KalmanFilter(), reference="ls")
    with pytest.raises(ValueError, match="quantiles must be in"):
        FilterGate(Fixed(0.0), KalmanFilter(), guard_grid=[None, 1.5])


def test_a_gated_run_tunes_on_validation_logs_and_reloads(run_cli, akit_root):
    code, uri = run_cli("model=cnn_kf_aug", "safeguard=gate")
    assert code == 0
    run = only_run(uri)
    assert run.info.status == "FINISHED" and run.data.tags["safeguard"] == "gate"
    assert "safeguard=gate" in run.info.run_name
    config = OmegaConf.create(mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/config.yaml"))
    assert config.model.safeguard.k is None and config.model.safeguard.guard_threshold is None  # input only
    assert config.model.physics.process_noise == 0.08  # conf/model/physics/kf.yaml: the input, not the tuned q
    k = float(run.data.tags["safeguard_k"])  # chosen after training, logged
    assert run.data.params["fitted/k"] == str(k)
    assert run.data.metrics["val/vrmse_best"] <= run.data.metrics["val/vrmse_network"] * (1 + 1e-6)  # float32
    trained = TrainedEstimator.from_run(run.info.run_id, uri)  # the fitted state from the checkpoint alone
    assert isinstance(trained.estimator, FilterGate) and trained.estimator.k == k
    assert str(trained.estimator.guard_quantile) == run.data.tags["safeguard_guard"]
    assert trained.estimator.network.physics.process_noise == float(run.data.params["fitted/network.physics.q"])
    traj = assert_reloads_its_test_predictions(trained, run.info.run_id, uri, akit_root)
    stream = trained.stream()  # on the vehicle, one epoch at a time: the same gated velocities
    streamed = np.array([stream.step(t, beams, imu) for t, beams, imu in trained.replay(traj)])
    np.testing.assert_allclose(streamed, trained.predict_trajectory(traj)[["v_pred_x", "v_pred_y", "v_pred_z"]],
                               rtol=1e-4, atol=1e-5)


def test_a_bad_gate_grid_stops_the_run(run_cli, capsys):
    code, uri = run_cli("model=cnn_kf_aug", "safeguard=gate", "model.safeguard.grid=[-1,2]")
    assert_clean_failure(code, uri, capsys, "model.safeguard (dvl_deeponet.models.safeguard.FilterGate): cannot be "
                                            "built from its values")
