"""Reading a study's runs from MLflow: the runs of its sweep, their kept validation score, their predictions."""

from __future__ import annotations

import mlflow
import numpy as np
import pandas as pd
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig


def find_runs(study: str, cfg: DictConfig) -> pd.DataFrame:
    """The FINISHED runs of `study` (tag study=<study>) in the selected sweep, one row per run."""
    runs = mlflow.search_runs(experiment_names=[cfg.experiment_name], max_results=50000,
                              filter_string=f"tags.study = '{study}' and attributes.status = 'FINISHED'")
    if "tags.role" in runs:  # a sweep's parent run holds no estimator: its jobs are the rows
        runs = runs[runs["tags.role"].isna()]
    if runs.empty:
        return runs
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


def validation_minimum(runs: pd.DataFrame, cfg: DictConfig) -> pd.Series:
    """val/vrmse_best of each run (the kept checkpoint's score); for runs logged before it, their least val/vrmse."""
    logged = runs.get("metrics.val/vrmse_best", pd.Series(np.nan, index=runs.index))
    client = MlflowClient(cfg.tracking_uri)
    # A resumed run carries its best from before the resume in val/vrmse_best, not in its val/vrmse history.
    values = [best if np.isfinite(best) else
              min((m.value for m in client.get_metric_history(run_id, "val/vrmse")), default=np.nan)
              for run_id, best in zip(runs["run_id"], logged.astype(float), strict=True)]
    return pd.Series(values, index=runs.index, dtype=float)


def with_trajectories(runs: pd.DataFrame, cfg: DictConfig) -> pd.DataFrame:
    """`runs` with each run's per-test-trajectory scores as columns `metrics.test/T<i>/<name>`, read from its table
    (tracking.TRAJECTORY_TABLE, mlflow.load_table); runs logged before the table have them as metrics already."""
    from ..tracking import TRAJECTORY_TABLE  # here, not above: tracking imports Lightning, which takes a second

    logged = runs.get("tags.mlflow.loggedArtifacts", pd.Series("", index=runs.index)).fillna("")
    tabled = runs[logged.str.contains(TRAJECTORY_TABLE, regex=False)]
    if tabled.empty:
        return runs
    client = MlflowClient(cfg.tracking_uri)
    found = pd.concat([client.load_table(experiment, TRAJECTORY_TABLE, list(rows["run_id"]), ["run_id"])
                       for experiment, rows in tabled.groupby("experiment_id")])
    long = found.melt(id_vars=["run_id", "trajectory"], var_name="name")
    long["column"] = "metrics.test/T" + long["trajectory"].astype(str) + "/" + long["name"]
    wide = long.pivot(index="run_id", columns="column", values="value")
    runs = runs.copy()
    for column in wide:
        values = runs["run_id"].map(wide[column])
        runs[column] = runs[column].fillna(values) if column in runs else values
    return runs


def logged_predictions(run_id: str, subset: str, tmp: str, cfg: DictConfig) -> pd.DataFrame | None:
    """A run's `<subset>_predictions.csv` (test or val) read from MLflow; None if the run has none."""
    try:
        local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=f"{subset}_predictions.csv",
                                                    dst_path=f"{tmp}/{subset}/{run_id}", tracking_uri=cfg.tracking_uri)
    except (OSError, MlflowException):
        return None
    return pd.read_csv(local)


def logged_draws(run_id: str, tmp: str, cfg: DictConfig) -> pd.DataFrame | None:
    """A run's drift draws (navigation.DRAW_COLUMNS) read from MLflow; None for a run logged before them."""
    from ..tracking import DRAWS_ARTIFACT  # here, not above: tracking imports Lightning, which takes a second

    try:
        local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=DRAWS_ARTIFACT,
                                                    dst_path=f"{tmp}/draws/{run_id}", tracking_uri=cfg.tracking_uri)
    except (OSError, MlflowException):
        return None
    return pd.read_csv(local)
