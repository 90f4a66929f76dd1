"""What a run may start with and end with: config values checked before any data is read, finite metrics after."""

from __future__ import annotations

import math
import re
import stat
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING
from urllib.parse import urlparse

from omegaconf import DictConfig, ListConfig

from .. import compat
from ..errors import ConfigError, DivergedError
from .runspec import learnable
from .schema import check_keys

if TYPE_CHECKING:  # torch is imported where a check needs it: store.py (the report's) imports this module
    import torch

# What a run's config may instantiate under model.*: a logged config.yaml is instantiated when a run is loaded
# (predict, export, the MLflow model), so anyone who can write to a store could otherwise have a reader call any
# importable callable. A target is judged by the object Hydra resolves it to, never by its string: Hydra follows
# attributes, so "dvl_deeponet.models.deeponet.torch.hub.load" starts like an estimator and reaches torch's hub
# loader. (Hydra 1.3.8's own target blocklist is best-effort by its own account.) Each kind: where its classes are
# defined, and the base class they derive from; only names under these packages are resolved (imported) at all.
ALLOWED_TARGETS = (("dvl_deeponet.models.", "dvl_deeponet.models.base.Estimator"),
                   ("torch.optim.", "torch.optim.optimizer.Optimizer"))
# A velocity error above this is no estimate (an AUV moves at a few m/s): the run fails, it is not a result.
MAX_VELOCITY_ERROR = 100.0  # m/s
VELOCITY_METRICS = ("vrmse", "vmae", "rmse_x", "rmse_y", "rmse_z")
MAX_EXPERIMENT_NAME = 256  # the width of MLflow's experiments.name column


def whole(value, name: str, minimum: int = 0, maximum: int | None = None, what: str = "a whole number",
          note: str = "") -> int:
    """`value` as an int within [minimum, maximum]; else a ConfigError naming the option `name`."""
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= minimum
    if not ok or (maximum is not None and value > maximum):
        bound = f"from {minimum} to {maximum}" if maximum is not None else f">= {minimum}"
        raise ConfigError(f"{name}={value}: expected {what} {bound}{note}")
    return value


def finite(value, name: str, minimum: float | None = None, what: str = "number") -> float:
    """`value` as a finite float (>= minimum); else a ConfigError naming the option `name`."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (minimum is not None and value < minimum):
        bound = f" >= {minimum:g}" if minimum is not None else ""
        raise ConfigError(f"{name}={value}: expected a finite {what}{bound}")
    return float(value)


def check_config(cfg: DictConfig) -> None:
    """Every run-level value a run reads, checked before any data is read (the data module checks data.*); their
    types (and flush_denormal's, a bool) Hydra checked while composing (schema.RunConfig)."""
    whole(cfg.seed, "seed", 0, 2**32 - 1)
    whole(cfg.threads, "threads", 1, what="a number of CPU threads")
    whole(cfg.seeds, "seeds", 1, what="a number of seeds")
    whole(cfg.members, "members", 1, what="a number of seeds trained together")
    if cfg.members > 1 and cfg.ckpt_path is not None:
        raise ConfigError(f"members={cfg.members} with ckpt_path: a training resumes one seed at a time "
                          "(a vectorized run writes no last.ckpt); resume it with members=1")
    whole(cfg.trainer.max_epochs, "trainer.max_epochs", 0, what="a whole number of epochs",
          note=" (0 scores the estimator as built, e.g. released weights, without training)")
    for key, allowed in (("gradient_clip_val", (None, 0)), ("accumulate_grad_batches", (1,))):
        if cfg.trainer.get(key, allowed[0]) not in allowed:  # Lightning's, for automatic optimization only
            raise ConfigError(f"trainer.{key}={cfg.trainer[key]}: not supported, a training step here is a whole "
                              "epoch that steps the optimizer per mini-batch itself (module.EpochSteps)")
    for name, weight in cfg.model.get("loss", {}).items():
        finite(weight, f"model.loss.{name}", 0.0, what="weight")  # eq. 34
    drift = finite(cfg.module.get("lambda_drift", 0.0), "module.lambda_drift", 0.0, what="weight")
    if drift and cfg.data.chunk < 2:
        raise ConfigError(f"module.lambda_drift={drift} with data.chunk={cfg.data.chunk}: the displacement loss "
                          "sums runs of consecutive epochs, expected data.chunk of at least 2 (e.g. 32)")
    check_keys(cfg)  # a `+key=value` Hydra added to a schema's node (data.*, split, variant)
    check_targets(cfg, "config")  # before anything of model.* is instantiated: check_optimizer builds one
    if learnable(cfg):  # a model-based estimator has no optimizer to check
        check_optimizer(cfg.model.optimizer)
    if cfg.ckpt_path is not None:
        check_checkpoint(Path(cfg.ckpt_path))
    check_parts(cfg)
    check_experiment_name(cfg.logger.mlflow.experiment_name)
    check_tracking_uri(cfg.logger.mlflow.tracking_uri)


def check_parts(cfg: DictConfig) -> None:
    """The config groups a run is built from: its MLflow record, the checkpoint it keeps, a _target_ each."""
    for group in ("logger", "callbacks"):
        for name, node in cfg.get(group, {}).items():
            if not isinstance(node, DictConfig) or "_target_" not in node:
                raise ConfigError(f"{group}.{name}: expected a config with a _target_ (see conf/{group}/)")
    if "mlflow" not in cfg.get("logger", {}):
        raise ConfigError("logger: the MLflow logger (logger.mlflow) is every run's record; keep it and add "
                          "others beside it, e.g. logger=[mlflow,csv]")
    if "best" not in cfg.get("callbacks", {}):
        raise ConfigError("callbacks: callbacks.best (the checkpoint of the lowest val/vrmse) is the one a run "
                          "keeps and tests; keep it and add others beside it, e.g. callbacks=early_stopping")


def check_optimizer(node: DictConfig) -> None:
    """model.optimizer: finite numbers, and what torch's own argument checks accept (on one dummy parameter)."""
    for key, value in node.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            finite(value, f"model.optimizer.{key}")
    import torch
    from hydra.utils import instantiate

    try:
        instantiate(node)([torch.nn.Parameter(torch.zeros(1))])
    except Exception as err:  # torch says which argument, e.g. "Invalid learning rate: -1.0"
        cause = err.__cause__ or err
        raise ConfigError(f"model.optimizer ({node.get('_target_')}): {one_line(cause)}") from None


def one_line(err: BaseException) -> str:
    """An exception's whole message on one line (a message cut at its first line may stop mid-sentence)."""
    return " ".join(str(err).split()) or type(err).__name__


def entries(node, path: str = ""):
    """Every (dotted key, key, value) of the mappings in a config tree, outermost first."""
    if isinstance(node, (DictConfig, Mapping)):
        for key, value in node.items():
            where = f"{path}.{key}" if path else str(key)
            yield where, key, value
            yield from entries(value, where)
    elif isinstance(node, (ListConfig, list, tuple)):
        for i, value in enumerate(node):
            yield from entries(value, f"{path}[{i}]")


def targets(node, path: str = "") -> list[tuple[str, str]]:
    """Every (dotted key, _target_) in a config tree."""
    return [(where, str(value)) for where, key, value in entries(node, path) if key == "_target_"]


def target_refusal(target) -> str:
    """Why `target` may not be instantiated from a logged config ('' if it may): it must resolve to a class derived
    from the base of ALLOWED_TARGETS whose package it is defined in (an estimator, a torch optimizer)."""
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
    """Every (dotted key, value) of a Hydra instantiation key other than _target_ in a config tree."""
    return [(where, value) for where, key, value in entries(node, path)
            if HYDRA_KEY.fullmatch(str(key)) and key != "_target_"]


def check_targets(cfg: DictConfig, where: str) -> None:
    """The estimator's config (model.*) names only this package's estimators and physics parts and torch
    optimizers, judged by the objects they resolve to, and no Hydra instantiation key but _target_ (and the
    optimizer's _partial_: true): loading a run instantiates it."""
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


def check_checkpoint(path: Path) -> None:
    """ckpt_path: a Lightning checkpoint a training can resume (weights, optimizer and loop states)."""
    if not path.is_file():
        raise ConfigError(f"ckpt_path={path}: no such checkpoint file")
    state = load_checkpoint(path, option="ckpt_path")
    missing = [key for key in ("epoch", "optimizer_states", "loops") if key not in state]
    if missing:
        raise ConfigError(f"ckpt_path={path}: not a resumable training checkpoint (no {', '.join(missing)}); "
                          "resume from a run's outputs/.../checkpoints/last.ckpt")


def check_resumes(path: Path, module: torch.nn.Module) -> None:
    """ckpt_path holds the weights and optimizer state of the run being resumed: same parameters, shapes and
    optimizer (a checkpoint of another model or setting would stop Lightning mid-restore, with a traceback)."""
    state = load_checkpoint(path, option="ckpt_path")
    saved, expected = state["state_dict"], module.state_dict()
    differ = ([f"{k} missing" for k in expected if k not in saved][:2]
              + [f"{k} unexpected" for k in saved if k not in expected][:2]
              + [f"{k} {tuple(saved[k].shape)} instead of {tuple(v.shape)}" for k, v in expected.items()
                 if k in saved and tuple(saved[k].shape) != tuple(v.shape)][:2])
    optimizer = module.configure_optimizers()
    saved_groups = [g for s in state.get("optimizer_states", []) for g in s.get("param_groups", [])]
    if not differ and saved_groups:
        keys = lambda group: sorted(k for k in group if k != "params")  # noqa: E731 (the settings an optimizer has)
        if [keys(g) for g in saved_groups] != [keys(g) for g in optimizer.param_groups]:
            differ.append(f"its optimizer has the settings {keys(saved_groups[0])}, not {type(optimizer).__name__}'s")
        elif [len(g["params"]) for g in saved_groups] != [len(g["params"]) for g in optimizer.param_groups]:
            differ.append("its optimizer holds another number of parameters")
    if differ:
        raise ConfigError(f"ckpt_path={path}: a checkpoint of another model or setting ({'; '.join(differ)}); resume "
                          "with the overrides of the run that wrote it (its .hydra/overrides.yaml)")


def check_monitors(cfg: DictConfig, logged: set[str]) -> None:
    """Every callback's `monitor` is a metric the validation logs: Lightning would stop at the first epoch's end."""
    for name, node in cfg.get("callbacks", {}).items():
        monitor = node.get("monitor") if isinstance(node, DictConfig) else None
        if monitor is not None and monitor not in logged:
            raise ConfigError(f"callbacks.{name}.monitor={monitor}: no such validation metric (one of "
                              f"{', '.join(sorted(logged))})")


def check_experiment_name(name) -> None:
    """logger.mlflow.experiment_name: a name MLflow can store (not empty, 256 characters at most)."""
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_EXPERIMENT_NAME:
        shown = f"{name[:40]!r}... ({len(name)} characters)" if isinstance(name, str) and len(name) > 40 else repr(name)
        raise ConfigError(f"logger.mlflow.experiment_name={shown}: expected a name of 1 to {MAX_EXPERIMENT_NAME} "
                          "characters, e.g. dvl-deeponet")


def load_checkpoint(path: Path, option: str = "ckpt", shown: str | None = None) -> dict:
    """A Lightning checkpoint as tensors and plain containers (weights_only: no code runs while loading).

    `option` names what the user gave (ckpt, ckpt_path) and `shown` where it came from (a run's artifact
    rather than the temporary file it was downloaded to)."""
    shown = shown or str(path)
    try:
        state = load_tensors(path)
    except Exception as err:  # missing, truncated or not a checkpoint: one user error
        raise ConfigError(f"{option}={shown}: cannot read it as a Lightning checkpoint ({load_error(err)})") from None
    if not isinstance(state, dict) or "state_dict" not in state:
        raise ConfigError(f"{option}={shown}: not a Lightning checkpoint (no state_dict)")
    return state


def load_tensors(path: Path):
    """torch.load of `path` as tensors and plain containers (weights_only: no code runs while loading), its warnings
    silenced: a refused file is one error line (load_error), not a warning before it."""
    import torch

    with warnings.catch_warnings():  # e.g. torch's note on a pickle protocol it may not read
        warnings.simplefilter("ignore")
        return torch.load(path, map_location="cpu", weights_only=True)


def load_error(err: BaseException) -> str:
    """Why load_tensors refused a file, on one line: for a weights-only refusal the unpickler's own reason (its
    first sentence), else the error's first line."""
    text = str(err).strip()
    if found := re.search(r"WeightsUnpickler error:\s*(.+)", text):  # around it: torch's advice to load unsafely
        text = "it holds objects other than tensors: " + re.split(r"(?<=\.)\s", found[1].strip())[0]
    return f"{type(err).__name__}: {text.splitlines()[0] if text else 'truncated or empty'}"


def not_a_regular_file(path: Path) -> str | None:
    """What `path` is when it exists and is no regular file (a link followed): 'a folder', 'a FIFO', ...; else None
    (a regular file, or nothing there)."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return None
    kinds = ((stat.S_ISREG, ""), (stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
             (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    kind = next((name for test, name in kinds if test(mode)), "not a regular file")
    if kind and path.is_symlink():
        kind += f" (it links to {path.resolve()})"
    return kind or None


def check_tracking_uri(uri: str | None) -> None:
    """logger.mlflow.tracking_uri: a SQLite file in an existing, writable folder, or a server (probed by tracking)."""
    if uri is None:
        return  # MLflow's default, sqlite:///mlflow.db in the working directory
    scheme = urlparse(uri).scheme
    if scheme in ("", "file") or (len(scheme) == 1 and uri[1:3] == ":\\"):  # a path (C:\ on Windows)
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: a path is MLflow's retired file store; give a database "
                          f"file as sqlite:///{Path(urlparse(uri).path or uri).resolve()} or a server as "
                          "http://HOST:PORT")
    if scheme != "sqlite":
        return
    path = uri.removeprefix("sqlite:///")
    if path == ":memory:" or not path:
        return
    folder = Path(path).parent
    if not folder.is_dir():  # SQLAlchemy would create the folders silently: a typo would make a new store
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: the folder {folder} does not exist (create it first)")
    writable_folder(folder, f"logger.mlflow.tracking_uri={uri}")
    if kind := not_a_regular_file(Path(path)):  # SQLite would block on a FIFO, or call a device a broken disk
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: {path} is {kind}, not a regular file; give a SQLite "
                          "database file, e.g. sqlite:///path/to/mlflow.db")
    try:
        if Path(path).exists():
            with open(path, "r+b"):
                pass
    except OSError as err:
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: cannot write {path} ({err.strerror or err})") from None


def writable_folder(folder: Path, option: str, create: bool = False) -> None:
    """Stop unless a file can be written in `folder` (created first if `create`): tried, since permission bits
    do not tell (root, read-only mounts)."""
    try:
        if create:
            folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise ConfigError(f"{option}: cannot write in {folder} ({err.strerror or err})") from None


def check_metrics(metrics: Mapping[str, float], step: int | None = None) -> None:
    """A logged metric is finite and a velocity error plausible (< MAX_VELOCITY_ERROR m/s): else the run
    fails, it never lands FINISHED with such a number."""
    at = f" at epoch {step}" if step is not None else ""
    for name, value in metrics.items():
        value = float(value)
        if not math.isfinite(value):
            raise DivergedError(f"{name}={value}{at}: not a finite number (diverged training? try a smaller "
                                "model.optimizer.lr); the run fails")
        if name.rsplit("/", 1)[-1] in VELOCITY_METRICS and value > MAX_VELOCITY_ERROR:
            raise DivergedError(f"{name}={value:.3g} m/s{at}: not a plausible velocity error (> "
                                f"{MAX_VELOCITY_ERROR:g} m/s); the run fails")
