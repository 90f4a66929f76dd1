"""Reading a study's runs from MLflow: the runs of its sweep, their kept validation score, their predictions.

Every artifact read here (predictions, drift draws, the test trajectories' table) is checked against what a run logs
before the report computes with it: a file that is not that is a DataError naming the run, the file and what was
expected (one `error:` line), never a traceback from deep inside pandas."""

from __future__ import annotations

import json
import math
import re
import tempfile
import zlib
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import RESOURCE_DOES_NOT_EXIST, ErrorCode
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

from ..data.layout import N_TRAJECTORIES
from ..errors import DataError
from ..scoring.navigation import DRAW_COLUMNS, KEYS
from ..scoring.predictions import PRED, TRUE
from ..tracking.versions import upgraded_runs
from .escape import console, shown

PREDICTION_COLUMNS = ["trajectory", "t", *TRUE, *PRED]  # what the report reads of <subset>_predictions.csv
SUBSETS = ("val", "test")  # the drift draws' subsets
TRAJECTORY = f"an A-KIT trajectory id, an integer 1-{N_TRAJECTORIES}"
TABLE_SHAPE = '{"columns": [names], "data": [[a value per column], ...]}'  # mlflow.log_table's JSON (orient split)
VAL_BEST = "metrics.val/vrmse_best"  # the kept checkpoint's validation VRMSE (a resumed run's: over both parts)
METRIC_NAME = re.compile(r"\w+")  # a column of the trajectory table: the <name> of test/T<i>/<name>


def find_runs(study: str, cfg: DictConfig) -> pd.DataFrame:
    """The FINISHED runs of `study` (tag study=<study>) in the selected sweep, one row per run."""
    runs = mlflow.search_runs(experiment_names=[cfg.experiment_name], max_results=50000,
                              filter_string=f"tags.study = '{study}' and attributes.status = 'FINISHED'")
    if "tags.role" in runs:  # a sweep's parent run holds no estimator: its jobs are the rows
        runs = runs[runs["tags.role"].isna()]
    if runs.empty:
        return runs
    runs = upgraded_runs(runs, MlflowClient(cfg.tracking_uri))
    runs["tags.sweep_id"] = runs.get("tags.sweep_id", pd.Series("", index=runs.index)).fillna("")
    if cfg.sweep == "latest":
        # Newest sweep by its last run; single runs (no sweep) count only when there is no sweep at all.
        swept = runs[runs["tags.sweep_id"] != ""] if (runs["tags.sweep_id"] != "").any() else runs
        newest = swept.groupby("tags.sweep_id")["start_time"].max().idxmax()
        return runs[runs["tags.sweep_id"] == newest]
    if cfg.sweep == "all":
        return runs
    return runs[runs["tags.sweep_id"] == str(cfg.sweep)]


def broken_off(study: str, sweeps: set[str] | None, cfg: DictConfig) -> str:
    """What in the sweeps `sweeps` (None: any) of `study` did not finish: the sweep itself (its parent run KILLED
    or FAILED, and why) and its jobs by status; '' when everything did."""
    runs = mlflow.search_runs(experiment_names=[cfg.experiment_name], max_results=50000,
                              filter_string=f"tags.study = '{study}' and attributes.status != 'FINISHED'")
    if runs.empty:
        return ""
    if sweeps is not None:
        runs = runs[runs.get("tags.sweep_id", pd.Series("", index=runs.index)).isin(sweeps - {""})]
    role = runs.get("tags.role", pd.Series(None, index=runs.index))
    parents, jobs = runs[role == "sweep"], runs[role != "sweep"]
    said = []
    for _, parent in parents.iterrows():
        why = parent.get("tags.killed_reason")
        said.append(f"sweep {parent['tags.sweep_id']} ended {parent['status']}"
                    + (f" ({why})" if isinstance(why, str) and why else ""))
    if not jobs.empty:
        counts = jobs["status"].value_counts()
        said.append("jobs not FINISHED (left out): " + ", ".join(f"{n} {status}" for status, n in counts.items()))
    return "; ".join(said)


def integer_tag(runs: pd.DataFrame, column: str, ids: str = "run_id") -> pd.Series:
    """The tag `column` of every run as integers (e.g. the window W, logged as text); a DataError naming the first
    run whose tag is not one."""
    values = pd.to_numeric(runs[column], errors="coerce")
    bad = values.isna() | (values != values.round())
    if bad.any():
        row = int(np.argmax(bad.to_numpy()))
        run = runs[ids].iloc[row] if ids in runs else f"#{row + 1}"
        raise DataError(f"run {console(run)}: its tag {column.removeprefix('tags.')} is "
                        f"{shown(runs[column].iloc[row])} (expected an integer)")
    return values.astype(int)


def trajectory_ids(run_id: str, text: object, param: str) -> list[int]:
    """The trajectory ids of a run's param `param` (a JSON list, e.g. split/test '[4, 5]'); a DataError naming the
    run and the param where it is not one."""
    try:
        ids = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        ids = None
    if not isinstance(ids, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                            and 1 <= i <= N_TRAJECTORIES for i in ids):
        raise DataError(f"run {console(run_id)}: its param {param} is {shown(text)} (expected a JSON list of "
                        f"A-KIT trajectory ids, integers 1-{N_TRAJECTORIES}, e.g. [4, 5])")
    return ids


def with_trajectories(runs: pd.DataFrame, cfg: DictConfig) -> pd.DataFrame:
    """`runs` with each run's per-test-trajectory scores as columns `metrics.test/T<i>/<name>`, read from its table
    (tracking.TRAJECTORY_TABLE, mlflow.log_table's JSON); runs logged before the table have them as metrics already."""
    from ..tracking.artifacts import TRAJECTORY_TABLE

    logged = runs.get("tags.mlflow.loggedArtifacts", pd.Series("", index=runs.index)).fillna("")
    tabled = runs[logged.str.contains(TRAJECTORY_TABLE, regex=False)]
    if tabled.empty:
        return runs
    with tempfile.TemporaryDirectory() as tmp:
        found = pd.concat([logged_trajectories(run_id, TRAJECTORY_TABLE, tmp, cfg) for run_id in tabled["run_id"]])
    long = found.melt(id_vars=["run_id", "trajectory"], var_name="name")
    long["column"] = "metrics.test/T" + long["trajectory"].astype(str) + "/" + long["name"]
    wide = long.pivot(index="run_id", columns="column", values="value")
    runs = runs.copy()
    for column in wide:
        values = runs["run_id"].map(wide[column])
        runs[column] = runs[column].fillna(values) if column in runs else values
    return runs


def logged_trajectories(run_id: str, name: str, tmp: str, cfg: DictConfig) -> pd.DataFrame:
    """A run's test trajectories' table `name` (its tag says it logged one): run_id, trajectory, a column per score."""
    try:
        local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=name, dst_path=f"{tmp}/{run_id}",
                                                    tracking_uri=cfg.tracking_uri)
    except MlflowException as err:  # any other fault is the store's (store.faults)
        if err.error_code != ErrorCode.Name(RESOURCE_DOES_NOT_EXIST):
            raise
        raise artifact_error(run_id, name, "is missing although the run's tag mlflow.loggedArtifacts lists it",
                             "the table the run logged") from err
    return trajectory_table(local, run_id, name)


def trajectory_table(local: str, run_id: str, name: str) -> pd.DataFrame:
    """The trajectory table at `local` (mlflow.log_table's JSON, TABLE_SHAPE) as a frame with run_id; a DataError
    naming the run and the file where it is not one: a trajectory id a row, a finite number (or null) a score."""
    columns, data = _table_json(local, run_id, name)
    odd = next((c for c in columns if not METRIC_NAME.fullmatch(c) or columns.count(c) > 1), None)
    if "trajectory" not in columns or odd is not None:
        raise artifact_error(run_id, name, "has no column trajectory" if odd is None else
                             f"has the column {shown(odd)} {'twice' if columns.count(odd) > 1 else ''}".strip(),
                             "a column trajectory and a column per score, each once, named by letters, digits and _")
    _check_cells(columns, data, run_id, name)
    frame = pd.DataFrame(data, columns=columns, dtype=float)
    check_ids(frame, run_id, name, "trajectory")
    if frame["trajectory"].duplicated().any():
        twice = frame.loc[frame["trajectory"].duplicated(), "trajectory"].iloc[0]
        raise artifact_error(run_id, name, f"has two rows of trajectory {twice}", "one row per test trajectory")
    return frame.assign(run_id=run_id)


def _table_json(local: str, run_id: str, name: str) -> tuple[list[str], list[list]]:
    """The columns and rows of the table JSON at `local`; a DataError naming the run and the file where it is no
    JSON, or not a table of names and rows as long as them."""
    try:
        content = json.loads(Path(local).read_bytes())
    except (ValueError, RecursionError) as err:  # not JSON, bytes that are no text, or nested beyond the parser
        raise artifact_error(run_id, name, f"is not JSON ({first_line(err)})",
                             f"MLflow's table JSON {TABLE_SHAPE}") from err
    columns = content.get("columns") if isinstance(content, dict) else None
    data = content.get("data") if isinstance(content, dict) else None
    if (not isinstance(columns, list) or not all(isinstance(c, str) for c in columns) or not isinstance(data, list)
            or not all(isinstance(row, list) and len(row) == len(columns) for row in data)):
        raise artifact_error(run_id, name, "is not a table", f"MLflow's table JSON {TABLE_SHAPE}, as many values "
                             "in each row as columns")
    return columns, data


def _check_cells(columns: list[str], data: list[list], run_id: str, name: str) -> None:
    """A DataError naming the first cell of a table's rows that is no finite number (a score may be null, a
    trajectory id may not)."""
    for row, values in enumerate(data, 1):
        for column, value in zip(columns, values, strict=True):
            if not (value is None and column != "trajectory") and not finite_number(value):
                raise artifact_error(run_id, name, f"holds {shown(value)} in column {column}, row {row}",
                                     TRAJECTORY if column == "trajectory" else "a finite number, or null")


def finite_number(value: object) -> bool:
    """Whether a JSON value is a number a float holds, not infinite (NaN: a score not given, as null)."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return False
    try:
        return not math.isinf(value)
    except OverflowError:  # an integer beyond any float
        return False


def logged_predictions(run_id: str, subset: str, tmp: str, cfg: DictConfig) -> pd.DataFrame | None:
    """A run's `<subset>_predictions.csv` (test or val) read from MLflow and checked (predictions_table); None if
    the run has none."""
    name = f"{subset}_predictions.csv"
    local = downloaded(run_id, name, f"{tmp}/{subset}/{run_id}", cfg)
    return None if local is None else predictions_table(local, run_id, name)


def predictions_table(local: str, run_id: str, name: str) -> pd.DataFrame:
    """The predictions at `local` (PREDICTION_COLUMNS of finite numbers, trajectory ids of A-KIT); a DataError
    naming the run and the file where they are not."""
    frame = csv_table(local, run_id, name, PREDICTION_COLUMNS)
    numbers(frame, run_id, name, PREDICTION_COLUMNS)
    check_ids(frame, run_id, name, "trajectory")
    return frame


def logged_draws(run_id: str, tmp: str, cfg: DictConfig) -> pd.DataFrame | None:
    """A run's drift draws (navigation.DRAW_COLUMNS) read from MLflow and checked (draws_table); None for a run
    logged before them."""
    from ..tracking.artifacts import DRAWS_ARTIFACT

    local = downloaded(run_id, DRAWS_ARTIFACT, f"{tmp}/draws/{run_id}", cfg)
    return None if local is None else draws_table(local, run_id, DRAWS_ARTIFACT)


def draws_table(local: str, run_id: str, name: str) -> pd.DataFrame:
    """The drift draws at `local`: DRAW_COLUMNS, the subset val or test, draws and trajectory ids integers, the rest
    finite numbers; a DataError naming the run and the file where they are not."""
    frame = csv_table(local, run_id, name, DRAW_COLUMNS)
    strange = ~frame["subset"].isin(SUBSETS)
    if strange.any():
        row = int(np.argmax(strange.to_numpy()))
        raise artifact_error(run_id, name, f"holds {shown(frame['subset'].iloc[row])} in column subset, row {row + 1}",
                             " or ".join(SUBSETS))
    numbers(frame, run_id, name, [c for c in DRAW_COLUMNS if c != "subset"])
    check_ids(frame, run_id, name, "trajectory")
    check_ids(frame, run_id, name, "draw", "a draw's index, an integer from 0", 0, None)
    if frame.duplicated(KEYS).any():  # navigation.ensemble_draws pairs the members' rows by these
        raise artifact_error(run_id, name, "has two rows of the same subset, draw, trajectory and t",
                             "one row per scored epoch and draw")
    return frame


def downloaded(run_id: str, name: str, folder: str, cfg: DictConfig) -> str | None:
    """The local path of the run's artifact `name`, downloaded into folder; None if the run has no such file."""
    try:
        return mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=name, dst_path=folder,
                                                   tracking_uri=cfg.tracking_uri)
    except (OSError, MlflowException):
        return None


def csv_table(local: str, run_id: str, name: str, columns: list[str]) -> pd.DataFrame:
    """The CSV file at `local` with at least `columns` and one row; a DataError naming the run and the file where it
    cannot be read as that (empty, truncated, not text, a broken gzip, columns missing)."""
    expected = f"a CSV table with the columns {', '.join(columns)}"
    try:
        frame = pd.read_csv(local)
    except pd.errors.EmptyDataError:
        raise artifact_error(run_id, name, "is empty", expected) from None
    # A parser's error and undecodable bytes are ValueErrors, a broken gzip an OSError, EOFError or zlib.error.
    except (ValueError, OSError, EOFError, zlib.error) as err:
        raise artifact_error(run_id, name, f"cannot be read as CSV ({first_line(err)})", expected) from err
    missing = [c for c in columns if c not in frame]
    if missing:
        raise artifact_error(run_id, name, f"has no column {', '.join(missing)}", expected)
    if frame.empty:
        raise artifact_error(run_id, name, "has no rows", f"{expected}, a row per scored epoch")
    return frame


def numbers(frame: pd.DataFrame, run_id: str, name: str, columns: list[str]) -> None:
    """Each of frame's `columns` as floats, in place; a DataError naming the first cell that is not a finite
    number (its column and row)."""
    for column in columns:
        values = (pd.Series(np.nan, frame.index) if frame[column].dtype == bool  # True is no number here
                  else pd.to_numeric(frame[column], errors="coerce").astype(float))
        bad = ~np.isfinite(values.to_numpy())
        if bad.any():
            row = int(np.argmax(bad))
            cell = frame[column].iloc[row]
            held = "has no value" if pd.isna(cell) else f"holds {shown(cell)}"  # an empty cell, a row cut short
            raise artifact_error(run_id, name, f"{held} in column {column}, row {row + 1}", "a finite number")
        frame[column] = values


def check_ids(frame: pd.DataFrame, run_id: str, name: str, column: str, expected: str = TRAJECTORY,
              least: int = 1, most: int | None = N_TRAJECTORIES) -> None:
    """The (numeric) column as integers, in place; a DataError naming its first value that is not an integer from
    least to most."""
    values = frame[column].to_numpy(dtype=float)
    bad = (values != np.round(values)) | (values < least) | (values > (np.inf if most is None else most))
    if bad.any():
        row = int(np.argmax(bad))
        raise artifact_error(run_id, name, f"holds {shown(f'{values[row]:g}')} in column {column}, row {row + 1}",
                             expected)
    frame[column] = values.astype(int)


def artifact_error(run_id: str, name: str, problem: str, expected: str) -> DataError:
    """The one-line error of a run's artifact that is not what the run logs: the run, the file, what was expected."""
    return DataError(f"run {console(run_id)}: its artifact {name} {problem} (expected {expected})")


def first_line(err: BaseException) -> str:
    """The first line of an exception's message, control characters escaped, at most 120 characters."""
    line = console(str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__)
    return line if len(line) <= 120 else f"{line[:119]}…"
