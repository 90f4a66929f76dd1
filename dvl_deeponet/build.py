"""Estimators from a config: what a run trains and what loading a trained run rebuilds, made the same way."""

from __future__ import annotations

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig

from .errors import ConfigError, UserError
from .models.base import Estimator
from .models.residual import Residual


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


def build_estimator(cfg: DictConfig, **overrides) -> Estimator:
    """The estimator of `cfg.model`; with `model.physics`, in residual form around that physics estimate."""
    estimator = instantiate_checked(cfg.model.estimator, "model.estimator", **overrides, _convert_="all")
    if "physics" in cfg.model:
        estimator = Residual(estimator, instantiate_checked(cfg.model.physics, "model.physics", _convert_="all"))
    return estimator
