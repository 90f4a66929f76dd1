"""Variant-III baselines: ELC (model-based virtual beams) and MissBeamNet (LSTM beam regression), then LS."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import torch
from helpers import only_run, runs_in
from hydra.utils import instantiate

from dvl_deeponet.errors import ConfigError
from dvl_deeponet.models.elc import ELC, zero_sway_velocity
from dvl_deeponet.models.missbeamnet import MissBeamNet
from dvl_deeponet.physics import beam_matrix, least_squares
from dvl_deeponet.tracking.runs import run_tags

H = beam_matrix().float()
#: The missing-beam sets of variant III (one or two beams, 0-based); the mirror pairs 1-4 / 2-3 do not span x-z.
ONE_OR_TWO_MISSING = [p for n in (1, 2) for p in itertools.combinations(range(4), n)]
MIRROR_PAIRS_LEFT = [(1, 2), (0, 3)]  # missing beams that leave only beams 1-4 or 2-3


def fake_batch(v: torch.Tensor, mask: torch.Tensor, noise: float = 0.0, seed: int = 0) -> dict[str, torch.Tensor]:
    """A batch of the contract from velocities v (B, W, 3) and availability mask (B, W, 4)."""
    g = torch.Generator().manual_seed(seed)
    y_full = v @ H.T + noise * torch.randn(v.shape[:-1] + (4,), generator=g)
    beams = y_full * mask
    B, W = mask.shape[:2]
    return {
        "branch": torch.randn(B, W, 10, generator=g), "tau": torch.zeros(B, 1), "beams": beams, "mask": mask,
        "imu_raw": torch.zeros(B, 100, 6), "y": beams[:, -1], "y_full": y_full[:, -1], "v": v[:, -1],
        "traj": torch.zeros(B, dtype=torch.long), "t": torch.arange(B, dtype=torch.float32),
    }


def random_velocity(B: int, W: int, seed: int = 0, constant: bool = False) -> torch.Tensor:
    """Surge around 1.8 m/s with real sway and heave, per epoch or constant over the window (B, W, 3)."""
    g = torch.Generator().manual_seed(seed)
    spread = torch.tensor([0.3, 0.4, 0.1])
    v = torch.tensor([1.8, 0.0, 0.1]) + spread * torch.randn(B, 1 if constant else W, 3, generator=g)
    return v.expand(B, W, 3).clone()


def with_missing(mask: torch.Tensor, missing: tuple[int, ...], epoch: int = -1) -> torch.Tensor:
    mask = mask.clone()
    mask[:, epoch, list(missing)] = 0.0
    return mask


# ---------------------------------------------------------------- ELC


@pytest.mark.parametrize("assumption", ["zero_sway", "last_velocity"])
def test_elc_shapes_and_all_beams_is_least_squares(assumption):
    batch = fake_batch(random_velocity(16, 3), torch.ones(16, 3, 4), noise=0.05)
    v_hat = ELC(assumption)(batch)
    assert v_hat.shape == (16, 3) and v_hat.dtype == torch.float32
    torch.testing.assert_close(v_hat, least_squares(batch["y"], H), rtol=0, atol=1e-6)
    assert not ELC(assumption).learnable  # the entry point skips fit


@pytest.mark.parametrize("missing", ONE_OR_TWO_MISSING)
def test_elc_keeps_measured_beams(missing):
    batch = fake_batch(random_velocity(8, 2), with_missing(torch.ones(8, 2, 4), missing), noise=0.05)
    for assumption in ("zero_sway", "last_velocity"):
        completed = ELC(assumption).complete_beams(batch)
        m = batch["mask"][:, -1] > 0
        assert torch.equal(completed[m], batch["y"][m])
        assert (completed[~m] != 0).all()  # the gaps hold virtual beams, not the zeros of the mask


@pytest.mark.parametrize("missing", [p for p in ONE_OR_TWO_MISSING if len(p) == 2 and p not in MIRROR_PAIRS_LEFT])
def test_elc_zero_sway_fills_with_no_sway(missing):
    # Two beams spanning x-z are fitted exactly with v_y = 0, so the output has no sway even from noisy beams.
    batch = fake_batch(random_velocity(32, 2), with_missing(torch.ones(32, 2, 4), missing), noise=0.05)
    v_hat = ELC("zero_sway")(batch)
    assert v_hat[:, 1].abs().max() < 1e-6
    assert v_hat[:, [0, 2]].abs().min() > 0


@pytest.mark.parametrize("missing", ONE_OR_TWO_MISSING)
def test_elc_zero_sway_virtual_beams_have_no_sway(missing):
    # Noise-free beams of a sway-free vehicle: every pattern gives v_y = 0; the ones spanning x-z give v exactly.
    v = random_velocity(16, 2)
    v[..., 1] = 0.0
    batch = fake_batch(v, with_missing(torch.ones(16, 2, 4), missing))
    v_hat = ELC("zero_sway")(batch)
    assert v_hat[:, 1].abs().max() < 1e-6
    if missing not in MIRROR_PAIRS_LEFT:
        torch.testing.assert_close(v_hat, batch["v"], rtol=0, atol=1e-5)


def test_zero_sway_velocity_is_finite_for_every_pattern():
    y = torch.randn(16, 4, dtype=torch.float64)
    patterns = torch.tensor(list(itertools.product([0.0, 1.0], repeat=4)), dtype=torch.float64)
    v = zero_sway_velocity(y, patterns, beam_matrix())
    assert torch.isfinite(v).all() and (v[:, 1] == 0).all()
    assert (v[0] == 0).all()  # no beam at all: no information, zero velocity
    assert v.abs().max() < 10 * y.abs().max()  # mirror pairs: minimum norm, not an exploding inverse


def test_elc_last_velocity_recovers_constant_velocity():
    # Noise-free beams, constant velocity, all beams at the window's first epoch: exact whatever is missing later.
    W = 5
    v = random_velocity(64, W, constant=True)
    g = torch.Generator().manual_seed(1)
    mask = (torch.rand(64, W, 4, generator=g) > 0.5).float()
    mask[:, 0] = 1.0
    mask[:4, -1] = 0.0  # robust to four missing beams: v_hat_{k-1} carries the estimate
    batch = fake_batch(v, mask)
    torch.testing.assert_close(ELC("last_velocity")(batch), batch["v"], rtol=0, atol=1e-5)
    # zero_sway cannot: the vehicle sways
    assert (ELC("zero_sway")(batch) - batch["v"]).abs().max() > 1e-2


def test_elc_last_velocity_without_history_is_zero_sway():
    mask = with_missing(torch.ones(8, 2, 4), (0, 1), epoch=0)
    mask = with_missing(mask, (0, 2), epoch=-1)
    batch = fake_batch(random_velocity(8, 2), mask, noise=0.05)
    one_epoch = {k: (v[:, -1:] if k in ("beams", "mask", "branch") else v) for k, v in batch.items()}
    torch.testing.assert_close(ELC("last_velocity")(one_epoch), ELC("zero_sway")(one_epoch))
    # W = 2 with beams missing at the first epoch: v_hat_{k-1} itself is the zero-sway fallback
    v_prev = ELC("zero_sway")({**batch, "y": batch["beams"][:, 0], "mask": batch["mask"][:, :1]})
    H64 = beam_matrix()
    completed = batch["mask"][:, -1] * batch["y"] + (1 - batch["mask"][:, -1]) * (v_prev @ H.T)
    torch.testing.assert_close(ELC("last_velocity")(batch), (completed.double() @ torch.linalg.pinv(H64).T).float())


def test_elc_clip_and_bad_options():
    batch = fake_batch(random_velocity(32, 2), with_missing(torch.ones(32, 2, 4), (0, 3)), noise=0.05)
    v_hat = ELC("zero_sway", clip=[[1.5, -0.1, -0.2], [2.0, 0.1, 0.2]])(batch)
    assert (v_hat[:, 0] >= 1.5).all() and (v_hat[:, 0] <= 2.0).all() and (v_hat[:, 1:].abs() <= 0.2 + 1e-7).all()
    assert ELC("zero_sway", clip=[-0.5, 0.5])(batch).abs().max() <= 0.5
    with pytest.raises(ConfigError, match="elc.assumption"):
        ELC("average")
    with pytest.raises(ConfigError, match="elc.clip"):
        ELC(clip=[1.0])


# ---------------------------------------------------------------- MissBeamNet


def small_missbeamnet(window: int) -> MissBeamNet:
    torch.manual_seed(0)
    return MissBeamNet(window=window, hidden_size=16)


def outage_batch(W: int = 6, B: int = 32) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(2)
    mask = (torch.rand(B, W, 4, generator=g) > 0.3).float()
    mask[: B // 4, -1] = 1.0  # some current epochs with every beam
    return fake_batch(random_velocity(B, W), mask, noise=0.05)


def test_missbeamnet_shapes_and_passes_measured_beams_through():
    net, batch = small_missbeamnet(6), outage_batch()
    net.eval()  # no dropout: the same regression in every call
    assert net(batch).shape == (32, 3) and net.regress_beams(batch).shape == (32, 4)
    completed, regressed = net.complete_beams(batch), net.regress_beams(batch)
    m = batch["mask"][:, -1] > 0
    assert torch.equal(completed[m], batch["y"][m])
    assert torch.equal(completed[~m], regressed[~m])
    torch.testing.assert_close(net(batch), least_squares(completed, H))
    full = batch["mask"][:, -1].sum(dim=1) == 4
    torch.testing.assert_close(net(batch)[full], least_squares(batch["y"][full], H))  # all beams: plain LS
    assert net.learnable


def test_missbeamnet_loss_looks_at_the_missing_beams_only():
    net, batch = small_missbeamnet(6), outage_batch()
    net.eval()  # no dropout: the same regression in every call
    terms = net.loss(batch)
    assert set(terms) == {"loss", "loss_beams"} and torch.equal(terms["loss"], terms["loss_beams"])
    m = batch["mask"][:, -1]
    expected = (((net.regress_beams(batch) - batch["y_full"]) ** 2) * (1 - m)).sum() / (1 - m).sum()
    torch.testing.assert_close(terms["loss"], expected)
    moved_measured = {**batch, "y_full": batch["y_full"] + 10.0 * m}  # y_full changes where beams are measured
    torch.testing.assert_close(net.loss(moved_measured)["loss"], terms["loss"])
    moved_missing = {**batch, "y_full": batch["y_full"] + 1.0 * (1 - m)}
    assert net.loss(moved_missing)["loss"] > terms["loss"] + 0.5
    no_outage = {**batch, "mask": torch.ones_like(batch["mask"])}
    assert net.loss(no_outage)["loss"] == 0


def test_missbeamnet_does_not_read_the_unmasked_beams_in_forward():
    net, batch = small_missbeamnet(6), outage_batch()
    net.eval()
    torch.testing.assert_close(net(batch), net({**batch, "y_full": torch.full_like(batch["y_full"], 99.0)}))


# ---------------------------------------------------------------- configuration and entry point


def test_elc_assumption_composes_into_the_estimator(compose_cfg):
    cfg = compose_cfg("model=elc", "elc.assumption=last_velocity", "variant=III")
    assert cfg.model.estimator.assumption == "last_velocity" and cfg.model.name == "elc-last_velocity"
    assert cfg.logger.mlflow.run_name == "III-elc-last_velocity-S1-W2-s0"
    estimator = instantiate(cfg.model.estimator, _convert_="all")
    assert isinstance(estimator, ELC) and estimator.assumption == "last_velocity" and estimator.clip is None
    assert compose_cfg("model=elc", "variant=III").model.estimator.assumption == "zero_sway"
    assert "clip" not in run_tags(cfg, True)
    clipped = compose_cfg("model=elc", "elc.clip=[-3,3]", "variant=III")
    assert clipped.model.estimator.clip == [-3, 3] and run_tags(clipped, True)["clip"] == "[-3, 3]"


def test_missbeamnet_config_sets_its_window(compose_cfg):
    cfg = compose_cfg("model=missbeamnet", "variant=III")
    assert cfg.data.window == 6 and cfg.model.estimator.window == 6
    assert compose_cfg("model=missbeamnet", "variant=III", "data.window=4").model.estimator.window == 4
    assert compose_cfg("variant=III").data.window == 2  # the other models keep the default
    assert isinstance(instantiate(cfg.model.estimator, _convert_="all"), MissBeamNet)


@pytest.mark.parametrize("model, variant", [("elc", "I"), ("missbeamnet", "II")])
def test_unserved_variant_exits_2_before_mlflow(run_cli, capsys, model, variant):
    code, uri = run_cli(f"model={model}", f"variant={variant}")
    assert code == 2
    err = capsys.readouterr().err
    assert f"model={model} cannot serve variant={variant}" in err and "variant III" in err and "model=ls" in err
    store = Path(uri.removeprefix("sqlite:///"))
    assert not store.exists() or not runs_in(uri)


@pytest.mark.parametrize("overrides, name", [
    (("model=missbeamnet", "variant=III", "model.estimator.hidden_size=32"),
     "III-missbeamnet-S1-W6-s0-max_epochs=1-drift_draws=1-hidden_size=32"),  # run_cli's overrides first
    (("model=elc", "elc.assumption=last_velocity", "variant=III"), "III-elc-last_velocity-S1-W2-s0-drift_draws=1"),
])
def test_run_through_the_entry_point(run_cli, overrides, name):
    code, uri = run_cli(*overrides, epochs=1)
    assert code == 0
    run = only_run(uri)
    assert run.info.status == "FINISHED" and run.info.run_name == name
    assert 0 < run.data.metrics["test/vrmse"] < 2.0
    if "model=missbeamnet" in overrides:
        assert "train/loss_beams" in run.data.metrics and "val/loss_beams" in run.data.metrics
