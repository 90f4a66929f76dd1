"""Low-frequency anchoring (models/anchor.py): what it keeps of the network and of calibrated LS, its frame, span."""

from __future__ import annotations

import pytest
import torch

from dvl_deeponet.data.inputs import window_indices
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.models.anchor import Anchored, yaw
from dvl_deeponet.models.base import Estimator
from dvl_deeponet.models.deeponet import DeepONet
from dvl_deeponet.physics import beam_matrix, least_squares

H = beam_matrix(20.0, [45.0, 135.0, 225.0, 315.0])
WINDOW, SPANS = 12, [1, 4, 9]


class Smoothed(Estimator):
    """The mean of LS over the sub-window plus a bias: lower VRMSE than LS, and a drift of its own."""

    inputs = frozenset({"beams"})

    def __init__(self, bias):
        super().__init__()
        self.bias = torch.tensor(bias)

    def forward(self, batch):
        return least_squares(batch["beams"].double(), H.double()).mean(1).float() + self.bias


class Biased(Estimator):
    """LS of the sub-window's last beams plus a fixed error per epoch (looked up by the beams' first value)."""

    inputs = frozenset({"beams", "y"})

    def __init__(self, error_of):
        super().__init__()
        self.error_of = error_of

    def forward(self, batch):
        return least_squares(batch["y"].double(), H.double()).float() + self.error_of(batch)


def track(n: int = 400, yaw_rate: float = 0.0, seed: int = 0) -> dict[str, torch.Tensor]:
    """n epochs at 1 s: a slowly varying body velocity, its noise-free beams, a constant yaw rate on gyro z."""
    k = torch.arange(n, dtype=torch.float64)
    v = torch.stack([1.2 + 0.3 * torch.sin(k / 40), 0.1 * torch.cos(k / 25), 0.05 * torch.sin(k / 15)], 1)
    imu = torch.zeros(n, 6, dtype=torch.float64)
    imu[:, 5] = yaw_rate
    return {"v": v, "beams": v @ H.double().T, "imu": imu, "k": k}


def windows(seq: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Every window of WINDOW epochs of the track as one batch of the batch contract."""
    idx = torch.from_numpy(window_indices(len(seq["v"]), WINDOW, WINDOW - 1))
    beams = seq["beams"][idx].float()
    return {"beams": beams, "mask": torch.ones_like(beams), "imu": seq["imu"][idx].float(), "y": beams[:, -1],
            "branch": torch.zeros(len(idx), WINDOW, 10), "v": seq["v"][idx[:, -1]].float(),
            "traj": torch.ones(len(idx), dtype=torch.long), "rotation": yaw(seq["imu"][idx[:, -1], 5] * seq["k"][
                idx[:, -1]]).float(), "dt": torch.ones(len(idx))}


def test_a_networks_constant_bias_is_replaced_by_calibrated_ls():
    """Noise-free beams: n = v + 5 cm/s forward, and the anchored estimate is v for every span, the network for 0."""
    anchored = Anchored(Biased(lambda b: torch.tensor([0.05, 0.0, 0.0])), SPANS, WINDOW, rotate=False)
    batch = windows(track())
    for span in SPANS:
        torch.testing.assert_close(anchored.anchored(batch, span), batch["v"], atol=2e-6, rtol=0)
    torch.testing.assert_close(anchored.anchored(batch, 0) - batch["v"], torch.tensor([0.05, 0, 0]).expand(
        len(batch["v"]), 3), atol=2e-6, rtol=0)


def test_the_means_turn_with_the_gyro():
    """An error fixed in the navigation frame (5 cm/s north) while the vehicle turns at 0.3 rad/s: turned with the
    gyro's yaw, the anchored estimate cancels it, as a mean in the body frame cannot."""
    rate, seq = 0.3, track(yaw_rate=0.3)
    seq["imu"][:, 0] = seq["k"]  # the epoch index, on a channel the anchoring does not read: the network's clock

    def north_error(batch):  # in the body frame of each sub-window's last epoch k, heading rate * k
        heading = rate * batch["imu"][:, -1, 0].double()
        return (yaw(-heading) @ torch.tensor([0.05, 0.0, 0.0], dtype=torch.float64)).float()

    batch = windows(seq)
    errors = {rotate: Anchored(Biased(north_error), SPANS, WINDOW, rotate=rotate).anchored(batch, 9) - batch["v"]
              for rotate in (True, False)}
    assert errors[True].abs().max() < 1e-4 < 0.01 < errors[False].abs().max()


def test_tuning_keeps_the_span_within_ls_drift_on_validation():
    """Two noisy draws; a network with a 3 cm/s bias drifts more than LS: the pick is a span that does not, and the
    checkpoint holds it."""
    g = torch.Generator().manual_seed(0)
    draws = []
    for _ in range(2):
        seq = track()
        seq["beams"] = seq["beams"] + 0.042 * torch.randn(seq["beams"].shape, generator=g, dtype=torch.float64)
        batch = windows(seq)
        batch["y_full"] = batch["y"]
        draws.append(batch)
    anchored = Anchored(Smoothed([0.03, 0.0, 0.0]), SPANS, WINDOW, rotate=False)
    tuned = anchored.tune_trained(draws)
    span, scores, ls_drift = tuned.choice["span"], anchored.tuning_scores, anchored.tuning_ls_drift
    assert scores[0][0] < scores[1][0] and scores[0][1] > ls_drift  # the network alone: better VRMSE, more drift
    assert span in SPANS[1:] and scores[span][1] <= ls_drift
    assert scores[span][0] == min(vrmse for vrmse, drift in scores.values() if drift <= ls_drift)
    fresh = Anchored(Smoothed([0.03, 0.0, 0.0]), SPANS, WINDOW, rotate=False)
    fresh.load_state_dict(anchored.state_dict())
    assert fresh.span == span
    torch.testing.assert_close(fresh(draws[0]), anchored(draws[0]))


def test_an_untuned_anchor_is_the_network_alone_and_bad_settings_are_named():
    network = Biased(lambda b: torch.tensor([0.05, 0.0, 0.0]))
    batch = windows(track(60))
    torch.testing.assert_close(Anchored(network, SPANS, WINDOW)(batch), network({"y": batch["y"]}))
    with pytest.raises(ConfigError, match=r"model.anchor.spans=\[0, 4\]"):
        Anchored(network, [0, 4], WINDOW)
    with pytest.raises(ConfigError, match=r"model.anchor.spans=\[13\]"):
        Anchored(network, [13], WINDOW)
    with pytest.raises(ConfigError, match="reads \\['tau'\\]"):
        Anchored(DeepONet(in_channels=10, window=4), SPANS, WINDOW)
    with pytest.raises(ValueError, match="a window of 60 epochs, built for 12"):
        Anchored(network, SPANS, WINDOW).anchored({"beams": torch.zeros(3, 60, 4)}, 4)
