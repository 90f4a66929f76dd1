"""The estimator protocol (models/base.py): every registered estimator keeps what it declares."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from dvl_deeponet.errors import VariantError
from dvl_deeponet.models.base import VARIANTS, Estimator
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.training.build import build_module
from dvl_deeponet.training.members import not_vectorizable

MODELS = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "conf" / "model").glob("*.yaml"))
# The batch contract's tensors (docs/design.md), model inputs and training targets alike
TRAINING_ONLY = {"v", "y_full", "t", "traj", "rotation", "dt"}
# What tune() chooses before training, by the model-based part that chooses it; the parts that hold fitted state.
CHOOSES = {"KalmanFilter": {"process_noise"}, "InertialFilter": {"process_noise", "bias_noise"},
           "FusedFilter": {"process_noise", "bias_noise"}}
FITTED = {"KalmanFilter", "InertialFilter", "CalibratedLeastSquares", "Anchored"}


def served(compose_cfg, model: str):
    """The config of `model` in the first variant it serves, and its estimator."""
    for variant in VARIANTS:
        cfg = compose_cfg(f"model={model}", f"variant={variant}")
        estimator = build_estimator(cfg)
        try:
            estimator.check_variant(variant)
        except VariantError:
            continue
        return cfg, estimator.eval()
    raise AssertionError(f"model={model} serves no variant")


def contract_batch(cfg, b: int = 5) -> dict[str, torch.Tensor]:
    """A batch of the batch contract with plausible values: every key an estimator might read."""
    g = torch.Generator().manual_seed(0)
    w, d = cfg.data.window, 10 if cfg.data.use_imu else 4
    mask = torch.ones(b, w, 4)
    mask[0, -1, 1] = 0.0  # one missing beam at the current epoch (variant III)
    beams = 0.5 + 0.1 * torch.randn(b, w, 4, generator=g)
    return {"branch": torch.randn(b, w, d, generator=g), "tau": torch.rand(b, 1, generator=g), "beams": beams * mask,
            "mask": mask, "imu_raw": torch.randn(b, 100, 6, generator=g), "y": (beams * mask)[:, -1],
            "y_full": beams[:, -1], "v": torch.randn(b, 3, generator=g), "t": torch.arange(b, dtype=torch.float32),
            "traj": torch.ones(b, dtype=torch.long), "imu": 0.1 * torch.randn(b, w, 6, generator=g),
            "rotation": torch.eye(3).expand(b, 3, 3), "dt": torch.ones(b)}


def is_leaf(estimator: Estimator) -> bool:
    return not any(isinstance(m, Estimator) for m in estimator.modules() if m is not estimator)


@pytest.mark.parametrize("model", MODELS)
def test_an_estimator_reads_exactly_its_declared_inputs(compose_cfg, model):
    cfg, estimator = served(compose_cfg, model)
    batch = contract_batch(cfg)
    assert estimator.inputs and not estimator.inputs & TRAINING_ONLY  # what a vehicle provides, no target
    with torch.no_grad():
        full = estimator(batch)
        restricted = estimator({k: batch[k] for k in estimator.inputs})  # KeyError here: it reads more
    torch.testing.assert_close(restricted, full, rtol=0, atol=0)
    if is_leaf(estimator):  # a composite's parts are checked as leaves; a gate reads its guard's input only when on
        for key in estimator.inputs:
            with pytest.raises(KeyError), torch.no_grad():
                estimator({k: batch[k] for k in estimator.inputs - {key}})


@pytest.mark.parametrize("model", MODELS)
def test_own_loss_replaces_eq_34_and_keeps_the_members_apart(compose_cfg, model):
    cfg, estimator = served(compose_cfg, model)
    batch = {k: v for k, v in contract_batch(cfg).items() if k not in ("rotation", "dt")}  # no drift loss: no runs
    module = build_module(cfg, estimator)
    terms = module.losses(batch)
    assert estimator.own_loss == (estimator.loss(batch) is not None)
    if estimator.own_loss:
        assert set(terms) == set(estimator.loss(batch)) and "loss_vel" not in terms
        assert "own training loss" in not_vectorizable(estimator)
    else:
        assert {"loss", "loss_vel", "loss_ls"} == set(terms)
        assert "own training loss" not in (not_vectorizable(estimator) or "")
    assert model != "missbeamnet" or estimator.own_loss  # trained on its regressed beams (eq. in missbeamnet.py)


@pytest.mark.parametrize("model", MODELS)
def test_tuning_happens_in_its_stage(compose_cfg, model):
    """Before training a filter part chooses its noise (a gate's filter waits); after training only a gate and an
    anchor choose."""
    cfg, estimator = served(compose_cfg, model)
    validation = [contract_batch(cfg, b=8)]
    chosen = estimator.tune(validation)
    has_kf = any(type(m).__name__ == "KalmanFilter" for m in estimator.modules())
    gated, anchored = cfg.model.get("safeguard") is not None, cfg.model.get("anchor") is not None
    node = "physics" if "physics" in cfg.model else "estimator"  # the part that chooses before training
    choosing = cfg.model[node]._target_.rpartition(".")[2]
    assert set(chosen) == CHOOSES.get(choosing, set()), chosen
    if chosen:
        grid = cfg.model[node].get("grid") or cfg.model[node].grid_q_v
        assert chosen["process_noise"] in grid
    assert estimator.tuned_after_training == (gated or anchored) and (has_kf or not gated)
    tuned = estimator.tune_trained(validation, validation)
    if gated:
        assert tuned.choice["k"] in cfg.model.safeguard.grid and tuned.validation_vrmse >= 0
    elif anchored:
        assert tuned.choice["span"] in [0, *cfg.model.anchor.spans] and tuned.validation_vrmse >= 0
    else:
        assert tuned is None


def same(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Equal shapes and values, NaN (a fitted value not chosen yet) equal to NaN."""
    return a.shape == b.shape and torch.allclose(a, b, rtol=0, atol=0, equal_nan=True)


def tuned_on(estimator: Estimator, cfg) -> list[dict[str, torch.Tensor]]:
    """`estimator` tuned in both stages on a synthetic validation batch; that batch."""
    validation = [contract_batch(cfg, b=8)]
    estimator.tune(validation)
    estimator.tune_trained(validation, validation)
    return validation


@pytest.mark.parametrize("model", MODELS)
def test_fitted_state_round_trips_through_the_state_dict(compose_cfg, model):
    """What tuning chose is in the state_dict: an estimator built from the (untouched) config and loaded from it
    predicts bit-identically; a checkpoint without it (written before it was saved) keeps the config's values."""
    cfg, estimator = served(compose_cfg, model)
    before = {k: v.clone() for k, v in estimator.fitted_state().items()}
    validation = tuned_on(estimator, cfg)
    fitted = estimator.fitted_state()
    assert set(fitted) <= set(estimator.state_dict()) and set(fitted) == set(before)
    model_based = any(type(m).__name__ in FITTED for m in estimator.modules())
    standardizes = cfg.model.estimator.get("normalized_target", False)  # the authors' DeepONet: target statistics
    # a filter's noise, a calibration, a gate's k, a covariance's recalibration; nothing else
    assert bool(fitted) == (model_based or standardizes or estimator.calibrated)
    assert estimator.calibrated == estimator.reports_covariance
    loaded = build_estimator(cfg).eval()  # the config was not written to: it builds the untuned estimator
    assert all(same(v, before[k]) for k, v in loaded.fitted_state().items())
    loaded.load_weights(estimator.state_dict())
    with torch.no_grad():
        assert torch.equal(loaded(validation[0]), estimator(validation[0]))
    old = build_estimator(cfg)
    old.load_weights({k: v for k, v in estimator.state_dict().items() if k not in fitted})  # no error
    assert all(same(v, before[k]) for k, v in old.fitted_state().items())
    if fitted:
        with pytest.raises(RuntimeError):  # anything else (unexpected, or missing weights) is still an error
            build_estimator(cfg).load_weights({"unexpected": torch.zeros(1)})


def test_the_gate_tuned_state_changes_its_output_and_travels(compose_cfg):
    """The gate's k and guard are what its forward reads: loaded into a fresh gate they give its velocities."""
    cfg, gate = served(compose_cfg, "deeponet_gate")
    validation = [contract_batch(cfg, b=8)]
    gate.tune_trained(validation, validation)
    gate.k = 0.0  # the filter alone: the fitted k is what forward uses
    fresh = build_estimator(cfg).eval()
    with torch.no_grad():
        assert not torch.equal(fresh(validation[0]), gate(validation[0]))  # untuned: the gate is open
        fresh.load_fitted(gate.fitted_state())
        fresh.network.load_state_dict(gate.network.state_dict())
        assert torch.equal(fresh(validation[0]), gate(validation[0]))
    with pytest.raises(ValueError, match="no fitted state"):
        fresh.load_fitted({"network.weight": torch.zeros(1)})
