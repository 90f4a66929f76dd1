"""What a run logs besides its metrics: its datasets, its fitted settings, the test trajectories' table, predictions,
drift draws, checkpoints and figures."""

from __future__ import annotations

import logging
import re
import tempfile
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import mlflow
import pandas as pd
from mlflow.data.dataset_source_registry import resolve_dataset_source
from mlflow.data.meta_dataset import MetaDataset
from mlflow.exceptions import MlflowException
from omegaconf import DictConfig

from ..config.checks import check_metrics
from ..scoring.drift import COLUMNS as DRIFT_COLUMNS
from ..scoring.metrics import NAMES as METRIC_NAMES
from ..scoring.plots import plt, vae_over_time  # plots selects the Agg backend before pyplot loads

if TYPE_CHECKING:  # the run's Lightning logger: the names of this module are read without Lightning (report)
    import torch

    from .logger import RunLogger

log = logging.getLogger(__name__)


def log_inputs(datamodule, cfg: DictConfig, logger: RunLogger) -> None:
    """The data each subset read, as MLflow datasets: A-KIT release, split, trajectories, digest of the files;
    the logged model's metrics name them (RunLogger.log_kept)."""
    with warnings.catch_warnings():  # MLflow registers its local-folder source twice and warns it is ambiguous
        warnings.simplefilter("ignore", UserWarning)
        source = resolve_dataset_source(str(Path(datamodule.data_root).resolve()))
    for subset, context in (("train", "training"), ("val", "validation"), ("test", "test")):
        ids = datamodule.split[subset]
        releases = "+".join(sorted({datamodule.trajectories[i].release for i in ids}))
        dataset = MetaDataset(source, name=f"A-KIT-{releases}-{cfg.split.name}-{subset}",
                              digest=datamodule.digest(subset)[:16])  # MLflow keeps 36 characters at most
        log_input(dataset, context, {"trajectories": ",".join(map(str, ids))})
        logger.datasets[subset] = dataset


def log_input(dataset: MetaDataset, context: str, tags: dict[str, str], attempts: int = 5) -> None:
    """mlflow.log_input, tried again when a parallel job created the same dataset between MLflow's check and
    insert (a tracking server answers UNIQUE constraint failed); the next try finds it."""
    for attempt in range(attempts):
        try:
            return mlflow.log_input(dataset, context=context, tags=tags)
        except MlflowException as err:
            if "unique constraint" not in str(err).lower() or attempt == attempts - 1:
                raise
            time.sleep(0.2 * (attempt + 1))


def log_fitted(state: dict[str, torch.Tensor]) -> None:
    """The fitted scalars of an estimator's fitted state (Estimator.fitted_state) as params fitted/<part.name>,
    e.g. fitted/q, once (NaN: none)."""
    mlflow.log_params({f"fitted/{key.replace('fitted_', '')}": float(value)
                       for key, value in state.items() if value.numel() == 1})


DRAWS_ARTIFACT = "drift_draws.csv.gz"
# The scores of each test trajectory, test/T<i>/<name>: one table of the run (a row a trajectory), not metric keys.
TRAJECTORY_KEY = re.compile(r"test/T(\d+)/(\w+)")
TRAJECTORY_TABLE = "test_trajectories.json"


def log_trajectories(scores: dict[str, float]) -> dict[str, float]:
    """The per-test-trajectory ones of `scores` (returned) as the run's table TRAJECTORY_TABLE: MLflow's log_table,
    which the run's Artifacts tab shows as a table and mlflow.load_table reads across runs (report.runs)."""
    found = {key: value for key, value in scores.items() if TRAJECTORY_KEY.fullmatch(key)}
    check_metrics(found, None)  # as every metric: a non-finite or absurd one fails the run
    rows: dict[int, dict[str, float]] = {}
    for key, value in found.items():
        traj, name = TRAJECTORY_KEY.fullmatch(key).groups()
        rows.setdefault(int(traj), {})[name] = value
    if rows:
        frame = pd.DataFrame.from_dict(rows, orient="index").sort_index()
        order = [*METRIC_NAMES, *DRIFT_COLUMNS]  # as the run's console table: velocity errors, then drift
        frame = frame[sorted(frame, key=lambda c: order.index(c) if c in order else len(order))]
        mlflow.log_table(frame.rename_axis("trajectory").reset_index(), TRAJECTORY_TABLE)
    return found


def log_test_artifacts(predictions: pd.DataFrame, validation: pd.DataFrame, best_checkpoint: str | None,
                       draws: pd.DataFrame | None = None, navigation: pd.DataFrame | None = None) -> None:
    """Test and validation predictions CSV, the drift score's draws and table (navigation.py), a VAE-over-time
    figure per test trajectory and the best checkpoint."""
    with tempfile.TemporaryDirectory() as tmp:
        for name, frame in (("test", predictions), ("val", validation)):
            frame.to_csv(Path(tmp) / f"{name}_predictions.csv", index=False)
        if draws is not None:  # what a seed ensemble's drift is computed from (report); gzip: ~10x smaller
            draws.to_csv(Path(tmp) / DRAWS_ARTIFACT, index=False, float_format="%.7g")
            navigation.to_csv(Path(tmp) / "navigation.csv", float_format="%.6g")
        mlflow.log_artifacts(tmp)
    for traj, rows in predictions.groupby("trajectory"):
        fig = vae_over_time(rows, f"Test trajectory {traj}: VAE over time ({mlflow.active_run().info.run_name})")
        mlflow.log_figure(fig, f"figures/vae_T{traj}.png")
        plt.close(fig)
    if best_checkpoint:
        mlflow.log_artifact(best_checkpoint, "checkpoints")
