"""Runs logged by earlier releases, brought to this release's record in one place.

A run this release logs carries the tag `schema_version` (SCHEMA_VERSION). What a run logged before that lacks is
made here from what it has, and nowhere else: its config (`upgraded_config`) and checkpoint (`upgraded_checkpoint`)
before an estimator is built from them, what to say of the bytecode its MLflow model may hold
(`EARLIER_MODEL_FILES`), and its row of the report's runs (`upgraded_runs`) before a table reads it.
The rest of the package reads only this release's keys.
"""

from __future__ import annotations

import copy
import re
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf, open_dict

from ..config.runspec import KEYS_TAG, OUTSIDE_KEYS, TRAINED_TAG
from ..data.inputs import INPUTS_KEY
from ..data.layout import packaged_data
from ..scoring.navigation import METRICS

if TYPE_CHECKING:  # loading a run imports this module, and needs no MLflow until it reads a store
    from mlflow.tracking import MlflowClient

SCHEMA_TAG = "schema_version"
SCHEMA_VERSION = "2"  # 1: every run logged before the tag
# data.* keys added after the first release: a config without them trained with conf/data/akit.yaml's values
DATA_KEYS = ("outage", "attitude", "checks", "clock", "imu_interval")
NAV_METRICS = [f"metrics.{subset}/nav/{name}" for subset in ("test", "val") for name in METRICS]
# The bytecode Python wrote beside a logged model's code file when MLflow imported it, in earlier releases. It is
# refused all the same: bytecode cannot be told from a tampered file that MLflow's own loader would run without
# reading untrusted data as code objects. The run's files (config, checkpoint) still serve.
EARLIER_MODEL_FILES = re.compile(r"__pycache__/velocity_model\.cpython-\d+\.pyc")
EARLIER_MODEL_HINT = ("; an earlier release left that bytecode where Python writes it: predict from the run's own "
                      "files instead (predict run_id=<id>, TrainedEstimator.from_run)")


def upgraded_config(cfg: DictConfig) -> DictConfig:
    """A run's resolved config with what an earlier release did not log.

    Args:
        cfg: the config as logged (resolved, no interpolation).

    Returns:
        A copy: the run's name under logger.mlflow.run_name (earlier: logger.run_name); each data key of DATA_KEYS
        the config lacks, whole or in part, taken from conf/data/akit.yaml. A config of this release is returned
        equal."""
    cfg = cfg.copy()
    with open_dict(cfg):
        old_name = OmegaConf.select(cfg, "logger.run_name")
        if old_name is not None and OmegaConf.select(cfg, "logger.mlflow.run_name") is None:
            OmegaConf.update(cfg, "logger.mlflow.run_name", old_name, force_add=True)
        if "data" in cfg:
            cfg.data = OmegaConf.merge({k: copy.deepcopy(packaged_data()[k]) for k in DATA_KEYS}, cfg.data)
    return cfg


def upgraded_checkpoint(state: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's dict with its input state (normalizer, alignment, envelope) under INPUTS_KEY.

    Args:
        state: the checkpoint as read (tensors and plain values only).

    Returns:
        `state`, or a copy whose input state moved from "AkitDataModule" (Lightning's key of the data module, where
        earlier releases kept it) to INPUTS_KEY."""
    if INPUTS_KEY in state or "AkitDataModule" not in state:
        return state
    return {k: v for k, v in state.items() if k != "AkitDataModule"} | {INPUTS_KEY: state["AkitDataModule"]}


def upgraded_runs(runs: pd.DataFrame, client: MlflowClient) -> pd.DataFrame:
    """The report's runs (mlflow.search_runs' frame) with what runs logged before SCHEMA_VERSION lack.

    Args:
        runs: one row per run.
        client: the store's client, for a run's val/vrmse history.

    Returns:
        A copy in which the rows without the schema tag have: val/vrmse_best (their least val/vrmse), the tag
        `trained` (whether they logged a training loss), the estimator keys (OUTSIDE_KEYS); the nav metrics
        columns exist for every row (NaN: a run logged before the drift score)."""
    runs = runs.copy()
    for column in (f"tags.{SCHEMA_TAG}", "metrics.val/vrmse_best", "metrics.train/loss", f"tags.{TRAINED_TAG}",
                   f"tags.{KEYS_TAG}", *NAV_METRICS):
        if column not in runs:
            runs[column] = np.nan if column.startswith("metrics.") else None
    old = runs[f"tags.{SCHEMA_TAG}"].isna()
    best = runs["metrics.val/vrmse_best"].astype(float)
    missing = old & best.isna()
    if missing.any():
        runs.loc[missing, "metrics.val/vrmse_best"] = [
            min((m.value for m in client.get_metric_history(run_id, "val/vrmse")), default=np.nan)
            for run_id in runs.loc[missing, "run_id"]]
    for tag, earlier in ((TRAINED_TAG, runs["metrics.train/loss"].notna().astype(str)),  # "True" / "False"
                         (KEYS_TAG, ",".join(OUTSIDE_KEYS))):
        column = runs[f"tags.{tag}"]
        runs[f"tags.{tag}"] = column.where(~old | column.notna(), earlier)
    return runs
