"""MLflow bookkeeping of one run: open it with name and tags, log its config, metrics and artifacts."""

from __future__ import annotations

import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import mlflow
import pandas as pd
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from lightning.pytorch.loggers import MLFlowLogger
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from .errors import ConfigError
from .plots import plt, vae_over_time  # plots selects the Agg backend before pyplot loads

MAX_METRICS_PER_BATCH = 1000  # MLflow's limit for one log_batch call
PROBE_TIMEOUT_S = 3.0


def tracking_uri(cfg: DictConfig) -> str:
    """The store a run logs to: logger.tracking_uri, else MLflow's default."""
    return cfg.logger.tracking_uri or mlflow.get_tracking_uri()


def check_tracking_server(uri: str, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Fail in seconds when an http(s) tracking server does not answer: MLflow itself retries for minutes."""
    if not uri.startswith(("http://", "https://")):
        return
    try:
        urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=timeout_s).close()
    except urllib.error.HTTPError:
        pass  # a server answered (e.g. 401 before authentication): MLflow takes it from here
    except (urllib.error.URLError, OSError, ValueError) as err:
        reason = getattr(err, "reason", err)
        raise ConfigError(f"logger.tracking_uri={uri}: no MLflow tracking server answers ({reason})") from None


class PrepareStore(Callback):
    """Hydra callback: create the MLflow store and experiment once, before parallel jobs race to create them.

    SQLite takes concurrent writers (each waits for the lock) but not concurrent schema creation.
    """

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        uri = tracking_uri(config)
        check_tracking_server(uri)
        client = MlflowClient(uri)
        if client.get_experiment_by_name(config.logger.experiment_name) is None:
            client.create_experiment(config.logger.experiment_name)


class RunLogger(MLFlowLogger):
    """Lightning's MLflow logger for a run that `open_run` owns: the run ends when `open_run` closes it.

    Metrics are buffered and written in one batch every `flush_every_s` seconds and when the run
    closes: a SQLite store pays per transaction, and per-epoch writes cost more than a small epoch.
    """

    def __init__(self, *args, flush_every_s: float = 10.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.flush_every_s = flush_every_s
        self._buffer: list[Metric] = []
        self._last_flush = time.monotonic()

    def log_metrics(self, metrics, step: int | None = None) -> None:
        now_ms = int(time.time() * 1000)
        self._buffer += [Metric(key, float(value), now_ms, step or 0) for key, value in metrics.items()]
        if time.monotonic() - self._last_flush > self.flush_every_s:
            self.flush()

    def flush(self) -> None:
        for i in range(0, len(self._buffer), MAX_METRICS_PER_BATCH):
            self.experiment.log_batch(self.run_id, metrics=self._buffer[i : i + MAX_METRICS_PER_BATCH])
        self._buffer = []
        self._last_flush = time.monotonic()

    def finalize(self, status: str = "success") -> None:
        self.flush()  # fit and test each finalize; the run's final status is set once, by open_run


def git_commit() -> str:
    """The commit of the code that ran, or 'unknown' outside a git checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def sweep_id() -> str:
    """The multirun a run belongs to (its sweep folder, shared by every job), or '' for a single run."""
    if HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN:
        return str(HydraConfig.get().sweep.dir)
    return ""


def run_tags(cfg: DictConfig) -> dict[str, str]:
    """The tags a study is filtered by; a model config adds its own under `model.tags` (null ones are left out)."""
    extra = {k: str(v) for k, v in cfg.model.get("tags", {}).items() if v is not None}
    if cfg.get("ckpt_path"):
        extra["resumed_from"] = str(Path(cfg.ckpt_path).resolve())
    return extra | {
        "variant": cfg.variant.name,
        "model": cfg.model.name,
        "split": cfg.split.name,
        "window": str(cfg.data.window),
        "seed": str(cfg.seed),
        "study": str(cfg.study),
        **({"search": str(cfg.search)} if cfg.get("search") else {}),
        "sweep_id": sweep_id(),
        "git_commit": git_commit(),
    }


@contextmanager
def open_run(cfg: DictConfig) -> Iterator[RunLogger]:
    """Start the MLflow run of `cfg` (FINISHED on success, FAILED on any error) and yield its logger."""
    uri = tracking_uri(cfg)
    mlflow.set_tracking_uri(uri)
    experiment = mlflow.set_experiment(cfg.logger.experiment_name)
    with mlflow.start_run(experiment_id=experiment.experiment_id, run_name=cfg.logger.run_name,
                          tags=run_tags(cfg)) as run:
        logger = RunLogger(experiment_name=cfg.logger.experiment_name, tracking_uri=uri, run_id=run.info.run_id)
        logger.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))
        mlflow.log_text(OmegaConf.to_yaml(cfg, resolve=True), "config.yaml")
        try:
            yield logger
        finally:
            logger.flush()  # every metric is in the store before the run is marked FINISHED or FAILED


def log_test_artifacts(predictions: pd.DataFrame, validation: pd.DataFrame, best_checkpoint: str | None) -> None:
    """Test and validation predictions CSV, a VAE-over-time figure per test trajectory and the best checkpoint."""
    with tempfile.TemporaryDirectory() as tmp:
        for name, frame in (("test", predictions), ("val", validation)):
            frame.to_csv(Path(tmp) / f"{name}_predictions.csv", index=False)
        mlflow.log_artifacts(tmp)
    for traj, rows in predictions.groupby("trajectory"):
        fig = vae_over_time(rows, f"Test trajectory {traj}: VAE over time ({mlflow.active_run().info.run_name})")
        mlflow.log_figure(fig, f"figures/vae_T{traj}.png")
        plt.close(fig)
    if best_checkpoint:
        mlflow.log_artifact(best_checkpoint, "checkpoints")
