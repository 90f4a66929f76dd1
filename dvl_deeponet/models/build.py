"""An estimator from a run's config: the one place one is made, for training, loading a trained run and the
benchmarks alike, so the allow-list of what a config may instantiate is checked for every caller."""

from __future__ import annotations

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig

from ..config.targets import check_targets
from ..errors import ConfigError, UserError
from .base import Estimator
from .residual import Residual


def instantiate_checked(node, option: str = "config", **kwargs):
    """hydra.utils.instantiate, a constructor's refusal of its arguments one ConfigError naming `option`.

    Args:
        node: the config node to instantiate (with its _target_).
        option: the node's key, for the message (e.g. model.estimator).
        **kwargs: passed to instantiate (arguments of the target, or Hydra's own such as _convert_).

    Returns:
        The object built.

    Raises:
        UserError: the constructor's own (e.g. a ConfigError of an estimator), unwrapped from Hydra's.
        ConfigError: the constructor raised TypeError, ValueError or RuntimeError (e.g. a negative layer width).
        InstantiationException: anything else, as Hydra raised it.
    """
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as err:
        cause = err.__cause__
        if isinstance(cause, UserError):
            raise cause from None
        if isinstance(cause, (TypeError, ValueError, RuntimeError)):  # e.g. a negative layer width
            raise ConfigError(f"{option} ({node.get('_target_')}): cannot be built from its values "
                              f"({type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''})"
                              ) from None
        raise


def build_estimator(cfg: DictConfig, where: str = "config", **overrides) -> Estimator:
    """The estimator of `cfg.model`, wrapped as its config says.

    With `model.physics`, in residual form around that physics estimate; with `model.anchor`, on calibrated LS's low
    frequencies (models/anchor.py); with `model.safeguard` (safeguard=gate), behind the filter gate; with
    `model.variance` (uncertainty=head), beside a variance head (models/variance.py); with `model.measurement`
    (model=ins_fused), that estimator built alike is the fused filter's measurement (`build_node`). The one place
    an estimator is made from a config, so the allow-list of what `model.*` may instantiate
    (config.targets.check_targets) is checked here, for every caller.

    Args:
        cfg: a run's config (composed, or read back from a store).
        where: what the refusal calls the config.
        **overrides: arguments of model.estimator's target beyond its config (instantiate's keywords).

    Returns:
        The estimator, wrapped as its config says.

    Raises:
        ConfigError: a target or Hydra key model.* may not instantiate, or a constructor's refusal of its values.
    """
    check_targets(cfg, where)
    return build_node(cfg.model, "model", **overrides)


def build_node(node: DictConfig, key: str, recalibrated: bool = True, **overrides) -> Estimator:
    """The estimator of one model node (`cfg.model`, or a part of it built the same way), wrapped as it says.

    With `<key>.measurement` (model=ins_fused), that node is built first, as an estimator of its own, and passed to
    `<key>.estimator` as its `measurement`.

    Args:
        node: the model node (its targets checked by check_targets).
        key: its dotted key, for the messages (e.g. model).
        recalibrated: whether its covariance gets the recalibration fitted on validation (the run's estimator; the
            fused filter's measurement is weighed by its (q_v, q_b) chosen on validation instead).
        **overrides: arguments of the node's estimator beyond its config (instantiate's keywords).

    Returns:
        The estimator, wrapped as the node says.
    """
    if node.get("measurement"):
        overrides["measurement"] = build_node(node.measurement, f"{key}.measurement", recalibrated=False)
    estimator = instantiate_checked(node.estimator, f"{key}.estimator", **overrides, _convert_="all")
    if "physics" in node:
        estimator = Residual(estimator, instantiate_checked(node.physics, f"{key}.physics", _convert_="all"))
    if node.get("anchor"):
        estimator = instantiate_checked(node.anchor, f"{key}.anchor", network=estimator, _convert_="all")
    if node.get("safeguard"):
        estimator = instantiate_checked(node.safeguard, f"{key}.safeguard", network=estimator, _convert_="all")
    if node.get("variance"):
        estimator = instantiate_checked(node.variance, f"{key}.variance", network=estimator, _convert_="all")
    if estimator.reports_covariance and recalibrated:
        estimator.add_calibration()  # fitted on validation once the estimator is kept (scoring.uncertainty)
    return estimator
