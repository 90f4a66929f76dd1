"""Hyper-parameter search (conf/hparams_search/*): a resumable Optuna study kept in one JSON file."""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from datetime import datetime
from pathlib import Path
from typing import Any

from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from optuna.distributions import (
    BaseDistribution,
    check_distribution_compatibility,
    distribution_to_json,
    json_to_distribution,
)
from optuna.exceptions import OptunaError
from optuna.samplers import TPESampler
from optuna.storages import InMemoryStorage
from optuna.study import StudyDirection
from optuna.trial import FrozenTrial, TrialState

from .. import compat
from ..errors import ConfigError

try:
    import fcntl
except ImportError:  # Windows: no lock, JsonStorage's digest check still refuses a file another search wrote
    fcntl = None

FORMAT = 1  # version of the JSON layout below
OPTION = "hparams_search.storage"
_HELD: dict[Path, int] = {}  # this process's study-file locks (fd), held until it exits


# optuna 2.10's RDBStorage (sqlite:///...) fails with SQLAlchemy 2 (AssertionError in get_current_version),
# hence a file of our own. One search process writes it at a time; a second one that wrote in between is
# detected at the next save rather than silently overwritten.
class JsonStorage(InMemoryStorage):
    """Optuna's in-memory storage that loads its studies from a JSON file and saves it whenever a trial finishes.

    Args:
        path: the study file (hparams_search.storage), resolved against the launching directory; its lock
            (`hold_lock`) is held for as long as the process lives.

    Raises:
        ConfigError: another search holds the file, the path is not a file, or it is not a study file of this
            program.
    """

    def __init__(self, path: str | os.PathLike):
        super().__init__()
        self.path = Path(path).resolve()  # the launching directory's, whatever a job later changes to
        self._digest: str | None = None  # of the file as this process last read or wrote it
        self._loading = False
        # Every study by id, in the order made, with the distributions of the trials loaded into it
        self.studies: dict[int, dict[str, BaseDistribution]] = {}
        hold_lock(self.path)
        if self.path.exists():
            if not self.path.is_file():
                raise ConfigError(f"{OPTION}={self.path}: not a file; give the path of a study file (*.json)")
            self._load()

    def __repr__(self) -> str:  # the sweeper logs "Storage: ..."
        return f"{type(self).__name__}({self.path})"

    def set_trial_state(self, trial_id: int, state: TrialState) -> bool:
        """Optuna's; a finished trial saves the file, after checking no other search wrote it."""
        if state.is_finished():
            self._check_unchanged()  # before the state changes: the sweeper's FAIL after this error is refused too
        changed = super().set_trial_state(trial_id, state)
        if changed and state.is_finished():
            self._save()
        return changed

    def create_new_study(self, study_name: str | None = None) -> int:
        """Optuna's; the study is also kept in `studies`."""
        study_id = super().create_new_study(study_name)
        self.studies[study_id] = {}
        return study_id

    def delete_study(self, study_id: int) -> None:
        """Optuna's; the study also leaves `studies`."""
        super().delete_study(study_id)
        del self.studies[study_id]

    def set_trial_param(self, trial_id: int, param_name: str, param_value_internal: float,
                        distribution: BaseDistribution) -> None:
        """Optuna's, checked against the distributions of the trials loaded from the file."""
        # As Optuna checks it against the study's earlier trials: a resumed search whose parameter changed its
        # kind (or its choices) stops instead of mixing two search spaces.
        loaded = self.studies[self.get_study_id_from_trial_id(trial_id)]
        if param_name in loaded:
            check_distribution_compatibility(loaded[param_name], distribution)
        super().set_trial_param(trial_id, param_name, param_value_internal, distribution)

    def create_new_trial(self, study_id: int, template_trial: FrozenTrial | None = None) -> int:
        """Optuna's; a finished trial added whole (study.add_trial) saves the file, except while loading it."""
        trial_id = super().create_new_trial(study_id, template_trial)
        if template_trial is not None and template_trial.state.is_finished() and not self._loading:
            self._save()  # study.add_trial: a finished trial arrives without a state change
        return trial_id

    def _load(self) -> None:
        self._loading = True  # create_new_trial must not save a half-loaded study over the whole file
        try:
            text = self.path.read_text()
            data = json.loads(text)
            if not isinstance(data, dict) or type(data.get("format")) is not int or data["format"] != FORMAT:
                raise ValueError(f"format {data.get('format') if isinstance(data, dict) else None}, not {FORMAT}")
            for study in data["studies"]:
                study_id = self.create_new_study(study["name"])
                self.set_study_directions(study_id, [StudyDirection[d] for d in study["directions"]])
                for key, value in study["user_attrs"].items():
                    self.set_study_user_attr(study_id, key, value)
                for key, value in study["system_attrs"].items():
                    self.set_study_system_attr(study_id, key, value)
                for record in study["trials"]:
                    trial = trial_from_json(record)
                    check_trial(trial, len(study["directions"]))
                    self.create_new_trial(study_id, template_trial=trial)
                    self.studies[study_id].update(trial.distributions)
        except (ValueError, KeyError, TypeError, AttributeError, IndexError, OptunaError) as err:
            raise ConfigError(f"{OPTION}={self.path}: not an Optuna study file of this program "
                              f"({type(err).__name__}: {str(err)[:200]}); move it away or point {OPTION} elsewhere"
                              ) from None
        finally:
            self._loading = False
        self._digest = hashlib.sha1(text.encode()).hexdigest()

    def _save(self) -> None:
        """Write every study's finished trials to the file, atomically (a crash never leaves half a file)."""
        self._check_unchanged()
        data = {"format": FORMAT, "studies": [
            {
                "name": self.get_study_name_from_id(study_id),
                "directions": [d.name for d in self.get_study_directions(study_id)],
                "user_attrs": self.get_study_user_attrs(study_id),
                "system_attrs": self.get_study_system_attrs(study_id),
                # A running or waiting trial is not saved: no later process can finish it.
                "trials": [trial_to_json(t) for t in self.get_all_trials(study_id, deepcopy=False)
                           if t.state.is_finished()],
            }
            for study_id in self.studies
        ]}
        text = json.dumps(data, indent=1)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=self.path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        self._digest = hashlib.sha1(text.encode()).hexdigest()

    def _check_unchanged(self) -> None:
        """Stop if another search wrote the file since this one read or wrote it (where locks do not hold)."""
        if self.path.is_file() and hashlib.sha1(self.path.read_bytes()).hexdigest() != self._digest:
            raise ConfigError(f"{OPTION}={self.path} was written by another search since this one read it: run "
                              "one search per study file at a time")


def hold_lock(path: Path) -> None:
    """Hold `path`.lock for as long as this process lives: a second search on the study file stops at once.

    The lock file holds the holder's pid. Without fcntl (Windows) nothing is locked.

    Args:
        path: the study file.

    Raises:
        ConfigError: the lock file cannot be written, or another search (named by its pid) holds it.
    """
    if fcntl is None or path in _HELD:
        return
    lock = path.with_name(path.name + ".lock")
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise ConfigError(f"{OPTION}={path}: cannot write in {lock.parent} ({err.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise ConfigError(f"{OPTION}={path}: another search (pid {holder}) is using this study file; wait for it "
                          f"to end, or give this search a file of its own ({OPTION}=...)") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    _HELD[path] = fd


def check_trial(trial: FrozenTrial, directions: int) -> None:
    """Check that a loaded trial is one a search can go on from: finished, its values and parameters consistent.

    Args:
        trial: the trial as loaded from the study file.
        directions: the study's number of objectives.

    Raises:
        ValueError: a trial not finished, a complete one without `directions` finite values, params and
            distributions naming different parameters, or a value outside its distribution.
    """
    if not trial.state.is_finished():
        raise ValueError(f"trial {trial.number} is {trial.state.name}, not finished")
    if trial.state == TrialState.COMPLETE:
        values = trial.values
        if (not isinstance(values, list) or len(values) != directions
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                           for v in values)):
            raise ValueError(f"trial {trial.number}: values {values!r}, not {directions} finite number(s)")
    if not isinstance(trial.params, dict) or set(trial.params) != set(trial.distributions):
        raise ValueError(f"trial {trial.number}: its params and distributions name different parameters")
    for name, value in trial.params.items():
        distribution = trial.distributions[name]
        if not compat.contains(distribution, value):
            raise ValueError(f"trial {trial.number}: {name}={value!r} outside its distribution {distribution}")


def trial_to_json(trial: FrozenTrial) -> dict[str, Any]:
    """A finished trial as plain JSON values (distributions through optuna's own JSON form).

    Args:
        trial: the finished trial.

    Returns:
        Its record: number, state, values, params, distributions, attributes, intermediate values and times.
    """
    return {
        "number": trial.number,
        "state": trial.state.name,
        "values": trial.values,
        "params": trial.params,
        "distributions": {k: json.loads(distribution_to_json(d)) for k, d in trial.distributions.items()},
        "user_attrs": trial.user_attrs,
        "system_attrs": trial.system_attrs,
        "intermediate_values": {str(k): v for k, v in trial.intermediate_values.items()},
        "datetime_start": trial.datetime_start and trial.datetime_start.isoformat(),
        "datetime_complete": trial.datetime_complete and trial.datetime_complete.isoformat(),
    }


def trial_from_json(record: dict[str, Any]) -> FrozenTrial:
    """The FrozenTrial of trial_to_json's record (its id and number are the storage's to assign).

    Args:
        record: a record of the study file.

    Returns:
        The trial.
    """
    return FrozenTrial(
        number=record["number"],
        state=TrialState[record["state"]],
        value=None,
        values=record["values"],
        datetime_start=record["datetime_start"] and datetime.fromisoformat(record["datetime_start"]),
        datetime_complete=record["datetime_complete"] and datetime.fromisoformat(record["datetime_complete"]),
        params=record["params"],
        distributions={k: json_to_distribution(json.dumps(d)) for k, d in record["distributions"].items()},
        user_attrs=record["user_attrs"],
        system_attrs=record["system_attrs"],
        intermediate_values={int(k): v for k, v in record["intermediate_values"].items()},
        trial_id=-1,
    )


# TPESampler(seed) starts its generators at `seed` in every process: a study resumed within its random
# start-up trials would repeat the points it already tried.
class ResumableTPESampler(TPESampler):
    """TPE whose random draws for trial k come from (seed, k): a resumed study samples as an uninterrupted one.

    Args:
        seed: the study's seed; None: draws as TPESampler does, unseeded.
        **kwargs: TPESampler's other arguments.
    """

    def __init__(self, seed: int | None = None, **kwargs):
        super().__init__(seed=seed, **kwargs)
        self.seed = seed

    def infer_relative_search_space(self, study, trial):
        """Optuna's, after reseeding the generators from (seed, trial number)."""
        # Called once per trial, before any of its parameters is sampled.
        if self.seed is not None:
            compat.reseed_tpe(self, [self.seed, trial.number])
        return super().infer_relative_search_space(study, trial)


# The Optuna sweeper alone: Optuna refuses a NaN, and the sweeper then crashes the whole search telling FAIL
# with that same value; an inf (Lightning keeps inf as the best score of an all-NaN training) is a COMPLETE
# trial. A FAIL trial is never the best one, and TPE models complete trials only.
class FailNonFinite(Callback):
    """Hydra callback: a job returning NaN or inf (diverged training) ends FAILED; the sweeper tells Optuna FAIL."""

    def on_job_end(self, config, job_return: JobReturn, **kwargs) -> None:
        """Mark a completed job whose value is NaN or inf as FAILED."""
        if job_return.status != JobStatus.COMPLETED:
            return
        value = job_return.return_value
        if isinstance(value, (int, float)) and not math.isfinite(value):
            job_return.status = JobStatus.FAILED
            job_return.return_value = ValueError(f"objective is {value} (val/vrmse_best): the trial failed")
