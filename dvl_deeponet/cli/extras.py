"""The install's extras (pyproject.toml's optional dependencies): the modules each brings, and the one line that names
the extra an option needs when it is not installed.

The default install serves a run, a study on the basic or joblib launcher, the report, predict and the MLflow UI; a
cluster launcher, a hyper-parameter search and the ONNX export each come with an extra. Without one, Hydra would
say "Could not load 'hydra/launcher/submitit_slurm'" or "Unknown plugin class", and the export a missing module.
Light on purpose (Hydra's errors, OmegaConf and the standard library): it is asked before anything is launched.
"""

from __future__ import annotations

import importlib.util
import re
import sys
from collections.abc import Sequence

from hydra.errors import MissingConfigException
from omegaconf import DictConfig, OmegaConf

from ..errors import ConfigError, causes

# extra -> the modules it brings: its Hydra plugin's package (absent, Hydra knows neither its configs nor its class),
# then the libraries behind it. tests/test_extras.py checks that these are pyproject.toml's extras.
EXTRAS: dict[str, tuple[str, ...]] = {
    "ray": ("hydra_plugins.hydra_ray_launcher", "ray"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "submitit"),
    "search": ("hydra_plugins.hydra_optuna_sweeper", "optuna"),
    "export": ("onnx", "onnxscript", "onnxruntime"),
}

# Hydra's config groups that a plugin fills, and the group the user chose it by, first (conf/hparams_search/*
# override the sweeper)
CHOSEN_BY = {"hydra/launcher": ("hydra/launcher",), "hydra/sweeper": ("hparams_search", "hydra/sweeper")}


class MissingExtra(ConfigError):
    """An option needs an extra of the install that is not installed (the message says how to install it)."""


def needs(option: str, extra: str, otherwise: str = "") -> str:
    """The one line: the option, the extra it needs and the command that installs it.

    Args:
        option: what the user gave, e.g. hydra/launcher=ray.
        extra: one of EXTRAS.
        otherwise: what serves without the extra, if anything (e.g. "formats=torchscript exports without it").

    Returns:
        e.g. `hydra/launcher=ray needs the extra 'ray': pip install -e ".[ray]"`.
    """
    return f"{option} needs the extra '{extra}': {install(extra)}" + (f"; {otherwise}" if otherwise else "")


def install(extra: str) -> str:
    """The command that installs an extra into the checkout's environment."""
    return f'pip install -e ".[{extra}]"'


def missing(extra: str) -> str | None:
    """The first module of an extra that is not installed.

    Args:
        extra: one of EXTRAS.

    Returns:
        The module's name; None when every module of the extra is there (found, not imported: Ray takes seconds).
    """
    for name in EXTRAS[extra]:
        try:
            if importlib.util.find_spec(name) is None:
                return name
        except (ImportError, ValueError):  # its parent package is missing, or the module is blocked (sys.modules)
            return name
    return None


def extra_of(module: str) -> str | None:
    """The extra that brings a module (or a class or function in it, given by its dotted path).

    Args:
        module: e.g. "ray._private", "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher".

    Returns:
        The extra's name; None for a module of the default install.
    """
    return next((extra for extra, modules in EXTRAS.items()
                 if any(module == m or module.startswith(f"{m}.") for m in modules)), None)


def require(extra: str, option: str, otherwise: str = "") -> None:
    """Stop unless the extra is installed.

    Args:
        extra: one of EXTRAS.
        option: the option that needs it, for the message.
        otherwise: what serves without the extra, for the message.

    Raises:
        MissingExtra: a module of the extra is not installed.
    """
    if missing(extra) is not None:
        raise MissingExtra(needs(option, extra, otherwise))


def check_plugins(config: DictConfig) -> None:
    """Stop a multirun whose launcher or sweeper is a plugin of an extra not installed, before anything is written.

    Hydra instantiates them after the multirun's callbacks have started (its output folder, its MLflow run).

    Args:
        config: the multirun's composed config.

    Raises:
        MissingExtra: naming the option as chosen (e.g. hydra/launcher=ray, hparams_search=deeponet_optuna).
    """
    choices = OmegaConf.select(config, "hydra.runtime.choices", default=None) or {}
    for group, chosen_by in CHOSEN_BY.items():
        target = OmegaConf.select(config, f"{group.replace('/', '.')}._target_", default=None)
        extra = extra_of(str(target or ""))
        if extra is not None and missing(extra) is not None:
            by = next((g for g in chosen_by if choices.get(g)), group)
            raise MissingExtra(needs(f"{by}={choices.get(by)}", extra))


def missing_extra_message(err: BaseException, argv: Sequence[str] | None = None) -> str | None:
    """The one line for an error that a missing extra caused, anywhere in its chain.

    Args:
        err: the exception a command raised: Hydra's missing plugin config (composing), its unknown plugin class
            (instantiating), or an import of a module of an extra.
        argv: the command line, to name the option as the user gave it (None: sys.argv[1:]).

    Returns:
        The message (`needs`); None when no missing extra is behind the error.
    """
    argv = sys.argv[1:] if argv is None else argv
    for e in causes(err):
        if isinstance(e, MissingConfigException) and e.missing_cfg_file:
            group, _, name = e.missing_cfg_file.rpartition("/")
            extra = extra_of(f"hydra_plugins.{plugin_package(group, name)}")
            if extra is not None and missing(extra) is not None:
                return needs(given(group, argv) or f"{group}={name}", extra)
        if (unknown := re.match(r"Unknown plugin class : '(.+)'", str(e))) and (extra := extra_of(unknown[1])):
            return needs(given("hydra/launcher", argv) or given("hydra/sweeper", argv) or unknown[1], extra)
        if isinstance(e, ModuleNotFoundError) and e.name and (extra := extra_of(e.name)):
            name = next(m for m in EXTRAS[extra] if e.name == m or e.name.startswith(f"{m}."))  # e.g. optuna
            return f"no module {name}: it comes with the extra '{extra}': {install(extra)}"
    return None


# the plugin package whose configs fill a group: Hydra's names for its launchers and sweepers
PLUGIN_CONFIGS = {"hydra/launcher": {"submitit_slurm": "hydra_submitit_launcher", "submitit_local":
                                     "hydra_submitit_launcher", "ray": "hydra_ray_launcher",
                                     "ray_aws": "hydra_ray_launcher"},
                  "hydra/sweeper": {"optuna": "hydra_optuna_sweeper"}}


def plugin_package(group: str, name: str) -> str:
    """The hydra_plugins package that registers a config (empty for one that no extra's plugin registers)."""
    return PLUGIN_CONFIGS.get(group, {}).get(name, "")


def given(group: str, argv: Sequence[str]) -> str | None:
    """The command line's choice that selects a config of the group: its own override or the one that chooses it.

    Args:
        group: a config group filled by a plugin (a key of CHOSEN_BY).
        argv: the command line.

    Returns:
        e.g. "hparams_search=deeponet_optuna" for the sweeper, "hydra/launcher=slurm"; None when none is given.
    """
    for by in CHOSEN_BY.get(group, (group,)):
        if chosen := next((a.lstrip("+") for a in argv if re.match(rf"\+{{0,2}}{re.escape(by)}=", a)), None):
            return chosen
    return None
