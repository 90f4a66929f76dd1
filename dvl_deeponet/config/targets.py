"""What a run's config may instantiate: the allow-list every estimator is built through (models.build), judged by the
objects the targets resolve to, and no Hydra instantiation key but _target_ (and the optimizer's _partial_)."""

from __future__ import annotations

import re
from collections.abc import Mapping
from types import ModuleType

from omegaconf import DictConfig, ListConfig

from .. import compat
from ..errors import ConfigError

# What a run's config may instantiate under model.*: a logged config.yaml is instantiated when a run is loaded
# (predict, export, the MLflow model), so anyone who can write to a store could otherwise have a reader call any
# importable callable. A target is judged by the object Hydra resolves it to, never by its string: Hydra follows
# attributes, so "dvl_deeponet.models.deeponet.torch.hub.load" starts like an estimator and reaches torch's hub
# loader. (Hydra 1.3.8's own target blocklist is best-effort by its own account.) Each kind: where its classes are
# defined, and the base class they derive from; only names under these packages are resolved (imported) at all.
ALLOWED_TARGETS = (("dvl_deeponet.models.", "dvl_deeponet.models.base.Estimator"),
                   ("torch.optim.", "torch.optim.optimizer.Optimizer"))


def entries(node, path: str = ""):
    """Every (dotted key, key, value) of the mappings in a config tree, outermost first.

    Args:
        node: a config tree (DictConfig, ListConfig or plain mappings and sequences).
        path: the dotted key of `node` itself ('' at the root); list items get `[i]`.

    Yields:
        (dotted key, key, value) of every mapping entry, a parent before its children.
    """
    if isinstance(node, (DictConfig, Mapping)):
        for key, value in node.items():
            where = f"{path}.{key}" if path else str(key)
            yield where, key, value
            yield from entries(value, where)
    elif isinstance(node, (ListConfig, list, tuple)):
        for i, value in enumerate(node):
            yield from entries(value, f"{path}[{i}]")


def targets(node, path: str = "") -> list[tuple[str, str]]:
    """Every (dotted key, _target_) in a config tree.

    Args:
        node: a config tree.
        path: the dotted key of `node` itself ('' at the root).

    Returns:
        (dotted key of the _target_, its value as text), outermost first.
    """
    return [(where, str(value)) for where, key, value in entries(node, path) if key == "_target_"]


def target_refusal(target) -> str:
    """Why `target` may not be instantiated from a logged config.

    A target may be instantiated when it resolves to a class derived from the base of the ALLOWED_TARGETS entry
    whose package it is defined in (an estimator, a torch optimizer); only names under those packages are resolved.

    Args:
        target: a `_target_` value of a config.

    Returns:
        '' if it may be instantiated, else why not (e.g. "resolves to the function load of torch.hub").
    """
    if not isinstance(target, str) or not target.startswith(tuple(package for package, _ in ALLOWED_TARGETS)):
        return "names nothing under " + " or ".join(package + "*" for package, _ in ALLOWED_TARGETS)
    try:
        found = compat.locate(target)
    except Exception as err:  # noqa: BLE001  a name that does not resolve is refused like any other
        return f"does not resolve ({type(err).__name__})"
    for package, base in ALLOWED_TARGETS:
        if (isinstance(found, type) and issubclass(found, compat.locate(base))
                and found.__module__.startswith(package)):
            return ""
    if isinstance(found, ModuleType):
        return f"resolves to the module {found.__name__}"
    kind = "class" if isinstance(found, type) else type(found).__name__
    name, module = getattr(found, "__qualname__", repr(found)), getattr(found, "__module__", "?")
    return f"resolves to the {kind} {name} of {module}"


# Hydra's instantiation keys (a key in underscores, as _target_) change what instantiating a node does: _partial_
# makes a function of it, _args_ passes arguments by position, _recursive_ and _convert_ change how its children are
# built. Under model.* only _target_ is taken, and the optimizer's _partial_: true (the module gives it the
# parameters later; every conf/model option sets it): a logged config with another would build something other
# than the estimator it names (an estimator as a partial fails when a run is loaded).
HYDRA_KEY = re.compile(r"_\w+_")


PARTIAL_OPTIMIZER = ("model.optimizer._partial_", True)


def hydra_keys(node, path: str = "") -> list[tuple[str, object]]:
    """Every (dotted key, value) of a Hydra instantiation key other than _target_ in a config tree.

    Args:
        node: a config tree.
        path: the dotted key of `node` itself ('' at the root).

    Returns:
        (dotted key, value) of every key in underscores (HYDRA_KEY, e.g. _partial_) but _target_.
    """
    return [(where, value) for where, key, value in entries(node, path)
            if HYDRA_KEY.fullmatch(str(key)) and key != "_target_"]


def check_targets(cfg: DictConfig, where: str) -> None:
    """Check that model.* instantiates only this package's estimators and physics parts and torch optimizers.

    Targets are judged by the objects they resolve to; no Hydra instantiation key but _target_ (and the optimizer's
    _partial_: true) is taken, since loading a run instantiates its config.

    Args:
        cfg: a run's config (composed, or read back from a store).
        where: what the message calls the config (e.g. "config", a run's config.yaml).

    Raises:
        ConfigError: a Hydra instantiation key other than those, or a _target_ that `target_refusal` refuses.
    """
    model = cfg.get("model", {})
    for key, value in hydra_keys(model, "model"):
        if (key, value) != PARTIAL_OPTIMIZER:
            allowed = f"{PARTIAL_OPTIMIZER[0]}: true" if key == PARTIAL_OPTIMIZER[0] else "_target_"
            raise ConfigError(f"{where}: {key}={value}: Hydra's instantiation key {key.rsplit('.', 1)[-1]} is not "
                              f"taken under model.* (only {allowed} is; remove it); refusing to instantiate it")
    for key, target in targets(model, "model"):
        if refusal := target_refusal(target):
            raise ConfigError(f"{where}: {key}={target} is not an estimator, physics part or optimizer of "
                              f"dvl_deeponet ({refusal}; allowed: classes of "
                              f"{' and '.join(f'{base} in {package}*' for package, base in ALLOWED_TARGETS)}); "
                              "refusing to instantiate it")
