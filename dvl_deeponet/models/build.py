"""An estimator from a run's config: the one place one is made, for training, loading a trained run and the
benchmarks alike, so the allow-list of what a config may instantiate is checked for every caller."""

from __future__ import annotations

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig

from ..config.checks import check_targets
from ..errors import ConfigError, UserError
from .base import Estimator
from .residual import Residual


def instantiate_checked(node, option: str = "config", **kwargs):
    """hydra.utils.instantiate; a constructor's refusal of its arguments is one ConfigError naming `option`."""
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
    """The estimator of `cfg.model`; with `model.physics`, in residual form around that physics estimate; with
    `model.anchor`, on calibrated LS's low frequencies (models/anchor.py); with `model.safeguard` (safeguard=gate),
    behind the filter gate.

    The one place an estimator is made from a config, so the allow-list of what `model.*` may instantiate
    (checks.check_targets) is checked here, for every caller; `where` names the config in its refusal."""
    check_targets(cfg, where)
    estimator = instantiate_checked(cfg.model.estimator, "model.estimator", **overrides, _convert_="all")
    if "physics" in cfg.model:
        estimator = Residual(estimator, instantiate_checked(cfg.model.physics, "model.physics", _convert_="all"))
    if cfg.model.get("anchor"):
        estimator = instantiate_checked(cfg.model.anchor, "model.anchor", network=estimator, _convert_="all")
    if cfg.model.get("safeguard"):
        estimator = instantiate_checked(cfg.model.safeguard, "model.safeguard", network=estimator, _convert_="all")
    return estimator
