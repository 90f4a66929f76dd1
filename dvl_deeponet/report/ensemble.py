"""Seed ensembles: the mean of the members' logged predictions, scored with the same VRMSE as one run."""

from __future__ import annotations

import tempfile
from collections.abc import Callable

import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig

from ..scoring.batched import VRMSE
from ..scoring.navigation import mixed_covariance
from ..scoring.predictions import COV, PRED, TRUE, covariance_columns, covariance_matrices
from ..scoring.uncertainty import uncertainty_scores
from .aggregate import estimators, seeds_text
from .departures import describe
from .nav import ensemble_nav
from .runs import logged_predictions


def ensemble_mean(members: dict[str, pd.DataFrame], subset: str = "test") -> tuple[pd.DataFrame | None, str]:
    """The members' mean v_pred per (trajectory, t); (None, why) unless every member holds the same rows."""
    keys = ["trajectory", "t", *TRUE]
    frames = [f.sort_values(["trajectory", "t"]).reset_index(drop=True) for f in members.values()]
    first = frames[0]
    if first.duplicated(["trajectory", "t"]).any():
        return None, f"a (trajectory, t) appears twice in the {subset} predictions"
    for seed, frame in zip(list(members)[1:], frames[1:], strict=True):
        if not frame[keys].equals(first[keys]):
            return None, (f"seed {seed} has other {subset} rows (trajectory, t, v_true) than seed "
                          f"{list(members)[0]}: not the same {subset} epochs")
    mean = first[keys].copy()
    mean[PRED] = np.mean([f[PRED].to_numpy(dtype=np.float64) for f in frames], axis=0)
    if all(set(COV) <= set(f) for f in frames):  # the members' equal mixture, as models.ensemble.SeedEnsemble's
        mean = mean.assign(**covariance_columns(mixed_covariance(frames, PRED, covariance_matrices)))
    return mean, ""


def covariance_scores(frame: pd.DataFrame, prefix: str) -> dict[str, float]:
    """The uncertainty scores (scoring.uncertainty) of a predictions table with a covariance, as <prefix><name>_mean
    (the report's columns); {} without one."""
    if not set(COV) <= set(frame):
        return {}
    rows = frame[np.isfinite(frame[PRED].to_numpy(dtype=np.float64)).all(axis=1)]
    scores = uncertainty_scores(torch.tensor(rows[PRED].to_numpy(np.float64)),
                                torch.tensor(covariance_matrices(rows)),
                                torch.tensor(rows[TRUE].to_numpy(np.float64)))
    named = {f"{prefix}{name}_mean": value for name, value in scores.items() if name != "sharpness"}
    if prefix == "val_":  # the mixture is fitted on no validation epoch: its coverage there is a held-out one
        named["val_coverage_95_held_out_mean"] = scores["coverage_95"]
    return named


def vrmse(frame: pd.DataFrame) -> float:
    """The VRMSE (section 4.2) of a predictions table, with the runs' own metric."""
    metric = VRMSE()
    metric.update(torch.tensor(frame[PRED].to_numpy(dtype=np.float64)),
                  torch.tensor(frame[TRUE].to_numpy(dtype=np.float64)))
    return float(metric.compute())


def ensemble_vrmse(members: dict[str, pd.DataFrame], subset: str = "test") -> tuple[float, str]:
    """VRMSE of the members' mean v_pred per (trajectory, t); (nan, why) unless every member holds the same rows."""
    mean, why = ensemble_mean(members, subset)
    return (np.nan, why) if mean is None else (vrmse(mean), "")


def member_predictions(members: pd.DataFrame, subset: str, logged: str, name: str, tmp: str,
                       cfg: DictConfig) -> tuple[dict[int, pd.DataFrame], list[str]]:
    """Each member's `<subset>_predictions.csv` (test or val) by seed, checked against the metric the run logged."""
    predictions, notes = {}, []
    for run_id, seed, value in zip(members["run_id"], members["seed"], members[logged], strict=True):
        frame = logged_predictions(run_id, subset, tmp, cfg)
        if frame is None:
            notes.append(f"{name} seed {seed}: no {subset}_predictions.csv, left out of the {subset} ensemble.")
            continue
        predictions[seed] = frame
        alone, _ = ensemble_vrmse({seed: predictions[seed]}, subset)
        if not np.isclose(alone, value, rtol=1e-5, atol=1e-7):
            notes.append(f"{name} seed {seed}: its {subset} predictions give VRMSE {alone:.6f}, the run logged "
                         f"{value:.6f}.")
    return predictions, notes


def ensemble_rows(runs: pd.DataFrame, name_of: Callable[[pd.Series], str], cfg: DictConfig,
                  varies: tuple[str, ...] = ()) -> tuple[pd.DataFrame, list[str]]:
    """A seed ensemble per estimator with >= 2 seeds, scored on test and, where its members logged them, validation.

    Args:
        runs: the study's learned runs.
        name_of: an estimator's name from its keys (a row of specs.estimator_keys' values).
        cfg: the report's config (the store the predictions are read from).
        varies: the settings the study sweeps, no departure from the paper's setup (departures.describe).

    Returns:
        One row per ensemble (kind 'ensemble', n its members, its scores as <metric>_mean, the estimator named
        '<name> ensemble (N)'), and the notes on what was left out.
    """
    frame, keys = estimators(runs)
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for group, members in frame.groupby(keys, dropna=False, sort=False):
            if len(members) >= 2:
                row, left_out = _ensemble_row(pd.Series(dict(zip(keys, group, strict=True))), members, name_of, varies,
                                             tmp, cfg)
                notes += left_out
                if row is not None:
                    rows.append(row)
    return _named(pd.DataFrame(rows)), notes


def _ensemble_row(keys: pd.Series, members: pd.DataFrame, name_of: Callable[[pd.Series], str],
                 varies: tuple[str, ...], tmp: str, cfg: DictConfig) -> tuple[dict | None, list[str]]:
    """The ensemble of one estimator's members (None where their test predictions give no score) and the notes on
    what it left out; its estimator name still without its size (_named)."""
    name = f"{name_of(keys)} {keys['split']}"
    scores, per_trajectory, seeds, notes = _ensemble_scores(members, name, tmp, cfg)
    if np.isnan(scores["test"]):
        return None, notes
    # Its drift: of the mean prediction of the same members on their shared noise draws.
    nav, why = ensemble_nav(list(members.loc[members["seed"].isin(seeds), "run_id"]), tmp, cfg)
    if why:
        notes.append(f"{name}: no drift score, {why}.")
    return ({**keys, "base": name_of(keys), "kind": "ensemble", "n": len(seeds), **per_trajectory, **nav,
             "vrmse_mean": scores["test"], "val_vrmse_mean": scores.get("val", np.nan),
             "setup": describe(members, varies), "note": f"mean v_pred of seeds {', '.join(map(str, seeds))}"}, notes)


def _ensemble_scores(members: pd.DataFrame, name: str, tmp: str,
                    cfg: DictConfig) -> tuple[dict[str, float], dict[str, float], list[int], list[str]]:
    """The VRMSE of the members' mean prediction on test and on validation (where the same members logged theirs),
    per test trajectory too, as a run has them, and with covariances their mixture's NLL and coverage; the seeds
    with test predictions; the notes on what was left out."""
    scores, per_trajectory, notes = {}, {}, []
    seeds: list[int] = []
    for subset, logged in (("test", "vrmse"), ("val", "val_vrmse")):
        predictions, missing = member_predictions(members, subset, logged, name, tmp, cfg)
        notes += missing
        if subset == "test":
            seeds = sorted(predictions)
        elif sorted(predictions) != seeds:
            continue  # validation predictions of other members than on test: no validation score
        mean, why = ensemble_mean(predictions, subset) if len(predictions) >= 2 else (None, "")
        if why:
            notes.append(f"{name}: no {subset} ensemble, {why}.")
        scores[subset] = np.nan if mean is None else vrmse(mean)
        if mean is not None:  # the mixture's NLL and coverage, not recalibrated beyond its members'
            per_trajectory |= covariance_scores(mean, "" if subset == "test" else "val_")
        if subset == "test" and mean is not None:
            per_trajectory |= {f"T{i}/vrmse_mean": vrmse(part) for i, part in mean.groupby("trajectory")}
    return scores, per_trajectory, seeds, notes


def _named(ensembles: pd.DataFrame) -> pd.DataFrame:
    """The ensembles with their estimator names: '<name> ensemble (N)', N one number or its range over the splits of
    one scenario and estimator."""
    if len(ensembles):
        size = ensembles.groupby(["variant", "base"])["n"].transform(lambda n: seeds_text(n))
        ensembles["estimator"] = ensembles["base"] + " ensemble (" + size + ")"
        ensembles = ensembles.drop(columns="base")
    return ensembles
