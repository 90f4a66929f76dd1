"""The reliability diagram of every estimator with a covariance: at each nominal coverage, the fraction of its test
epochs inside that chi^2_3 ellipsoid (scoring.uncertainty.reliability), pooled over its runs' test predictions; a
calibrated covariance lies on the diagonal. One figure per scenario."""

from __future__ import annotations

import tempfile

import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig

from ..scoring.plots import plt
from ..scoring.predictions import COV, PRED, TRUE, covariance_matrices
from ..scoring.uncertainty import LEVELS, reliability
from .aggregate import estimators, label
from .escape import figure
from .runs import logged_predictions
from .scenarios import scenarios_in

COVERED = "metrics.test/coverage_95"  # a run that scored a covariance


def reliability_curves(runs: pd.DataFrame, cfg: DictConfig) -> dict[str, np.ndarray]:
    """Per estimator (its table label) of the runs with a covariance: the observed coverage at each of LEVELS over
    every test epoch of its runs (their test_predictions.csv), every split or fold pooled."""
    if COVERED not in runs:
        return {}
    runs = runs[runs[COVERED].notna()]
    if runs.empty:
        return {}
    frame, keys = estimators(runs)
    keys = [k for k in keys if k != "split"]  # pooled over the splits or folds
    curves = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _, group in frame.groupby(keys, dropna=False, sort=False):
            tables = [logged_predictions(run_id, "test", tmp, cfg) for run_id in group["run_id"]]
            tables = [t for t in tables if t is not None and set(COV) <= set(t)]
            if not tables:
                continue
            pooled = pd.concat(tables, ignore_index=True)
            pooled = pooled[np.isfinite(pooled[PRED].to_numpy()).all(axis=1)]
            curves[label(group.iloc[0], frame, keys)] = reliability(
                torch.tensor(pooled[PRED].to_numpy(np.float64)),
                torch.tensor(covariance_matrices(pooled)), torch.tensor(pooled[TRUE].to_numpy(np.float64)))
    return curves


def reliability_figure(runs: pd.DataFrame, cfg: DictConfig, title: str) -> plt.Figure | None:
    """The reliability diagram of one scenario's runs: observed against nominal coverage per estimator, the diagonal
    dashed; None when no run of it has a covariance."""
    curves = reliability_curves(runs, cfg)
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 6.4), layout="constrained")
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
    for i, (name, observed) in enumerate(curves.items()):
        ax.plot(LEVELS, observed, "o-", ms=3, color=plt.get_cmap("tab20")(i % 20), label=name)
    ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="nominal coverage of the χ²₃ ellipsoid",
           ylabel="observed fraction of test epochs inside", title=figure(title))
    ax.legend(fontsize=8, loc="upper left")
    return fig


def reliability_figures(runs: pd.DataFrame, cfg: DictConfig, study: str) -> dict[str, plt.Figure | None]:
    """fig_<study>_reliability_<scenario>.png per scenario with runs (None where none has a covariance)."""
    return {f"fig_{study}_reliability_{variant}.png": reliability_figure(
        runs[runs["tags.variant"] == variant], cfg, f"Scenario {variant}: reliability of the velocity covariance")
            for variant in scenarios_in(runs["tags.variant"])}
