"""Dead-reckoned test tracks: GT, least squares, the Kalman filter and the learned estimator validation picks."""

from __future__ import annotations

import tempfile
from collections.abc import Mapping

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ..data.ground_truth import GT_T
from ..data.layout import COVERAGE_SLACK_S, covers
from ..scoring.drift import Drift, drifts
from ..scoring.plots import plt
from . import nav
from .aggregate import estimators, label
from .escape import figure
from .maps import report_trajectories
from .runs import VAL_BEST, artifact_error, logged_predictions
from .specs import display, trained

REFERENCES = ("ls", "kf")  # drawn beside the learned pick wherever the study ran them
COLOURS = {"ls": "C0", "kf": "C1"}  # by model, the same in every figure; other estimators C2, C3, ...
# What nav.pick reads of each run: its validation VRMSE and validation drift score.
PICK_COLUMNS = ["val_vrmse", "val_nav_drift_ratio", "val_nav_drift_final_m", "val_nav_ls_drift_final_m"]


def best_per_split(runs: pd.DataFrame) -> pd.DataFrame:
    """Per split, the run of the lowest validation VRMSE (of one estimator: its seed chosen on validation)."""
    ranked = runs.sort_values(VAL_BEST, na_position="last")
    return ranked.groupby("tags.split", sort=True).head(1)


def validation_pick(runs: pd.DataFrame, cfg: DictConfig) -> tuple[str, pd.DataFrame] | None:
    """The learned estimator validation picks under cfg.select (nav.pick: means over seeds, then over the splits,
    every split scored) and its runs; None without one. Test scores take no part."""
    learned = runs[trained(runs)]
    if learned.empty:
        return None
    frame, keys = estimators(nav.with_nav(learned.assign(val_vrmse=learned[VAL_BEST])))
    others = [k for k in keys if k != "split"]
    splits = set(frame["split"])
    scores, groups = [], []
    for _, group in frame.groupby(others, dropna=False, sort=False):
        per_split = group.groupby("split")[PICK_COLUMNS].mean()
        if set(per_split.index) == splits:
            scores.append(per_split.mean(skipna=False).add_suffix("_mean"))  # NaN unless every split has it
            groups.append(group.index)
    chosen, _ = nav.pick(pd.DataFrame(scores), nav.select_rule(cfg)) if scores else (None, "")
    if chosen is None:
        return None
    index = groups[chosen]
    name = label(frame.loc[index[0]], frame, [k for k in others if k != "variant"])
    return name, learned.loc[index]


def reference_names(runs: pd.DataFrame) -> dict[str, str]:
    """{model: display name} of the references (REFERENCES) among the runs."""
    frame, _ = estimators(runs)
    return {m: display(frame, m) for m in REFERENCES if (frame["model"] == m).any()}


def track_runs(runs: pd.DataFrame, cfg: DictConfig) -> dict[str, pd.DataFrame]:
    """{name: one run per split} of least squares and the Kalman filter (where run) and the learned validation pick."""
    chosen = {name: best_per_split(runs[runs["tags.model"] == m]) for m, name in reference_names(runs).items()}
    pick = validation_pick(runs, cfg)
    if pick is not None:
        chosen[f"{pick[0]} (validation pick)"] = best_per_split(pick[1])
    return chosen


def predictions_of(chosen: Mapping[str, pd.DataFrame], cfg: DictConfig) -> dict[str, pd.DataFrame]:
    """Each estimator's logged test predictions over its runs (one per split; column run_id: whose rows), runs
    without them left out."""
    frames = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, picked in chosen.items():
            parts = [logged_predictions(run_id, "test", tmp, cfg) for run_id in picked["run_id"]]
            parts = [part.assign(run_id=run_id) for run_id, part in zip(picked["run_id"], parts, strict=True)
                     if part is not None]
            if parts:
                frames[name] = pd.concat(parts, ignore_index=True)
    return frames


def check_times(predictions: Mapping[str, pd.DataFrame], gts: Mapping[int, np.ndarray]) -> None:
    """A DataError naming the run whose test predictions lie at times its trajectory's GT does not cover (the GT
    would be extrapolated to them)."""
    for frame in predictions.values():
        for (run_id, traj), rows in frame.groupby(["run_id", "trajectory"]):
            t, span = np.sort(rows["t"].to_numpy(dtype=float)), gts[int(traj)][:, GT_T]
            if not covers(span, t, COVERAGE_SLACK_S):
                raise artifact_error(run_id, "test_predictions.csv", f"has times {t[0]:.3f}-{t[-1]:.3f} s on "
                                     f"trajectory {int(traj)}, whose GT spans {span[0]:.3f}-{span[-1]:.3f} s",
                                     "the times of that trajectory's DVL epochs")


def report_gts(cfg: DictConfig, ids: list[int]) -> dict[int, np.ndarray] | None:
    """The GT arrays of trajectories ids from the report's data (data_root, cache_dir); None, with a note, without."""
    found = report_trajectories(cfg, ids, "dead-reckoned tracks")
    return None if found is None else {i: t.gt for i, t in found.items()}


def drift_tracks_figure(predictions: Mapping[str, pd.DataFrame], gts: Mapping[int, np.ndarray], title: str,
                        ids: list[int] | None = None, colours: Mapping[str, str] | None = None) -> plt.Figure:
    """Per test trajectory (ids: these only): east vs north (m) of GT and of each estimator (GT + its drift), and
    |drift| over time; colours: {name: colour} of those drawn alike in every figure (COLOURS)."""
    tracks = {name: drifts(frame, gts) for name, frame in predictions.items()}
    ids = ids or sorted({i for found in tracks.values() for i in found})
    fig, axes = plt.subplots(2, len(ids), figsize=(max(3.6 * len(ids), 9.0), 7.6), layout="constrained",
                             squeeze=False, height_ratios=[3, 2])
    for (top, bottom), i in zip(axes.T, ids, strict=True):
        _track_panel(top, bottom, i, tracks, colours or {})
    axes[1][0].legend(loc="upper left", fontsize="x-small")
    axes[0][0].legend(loc="best", fontsize="x-small")
    fig.suptitle(f"{title}\nGT: its velocity dead-reckoned from the first scored epoch; an estimator: GT plus its "
                 "drift ∫ R (v̂ − v) dt", fontsize="medium")
    return fig


def _track_panel(top: plt.Axes, bottom: plt.Axes, i: int, tracks: Mapping[str, Mapping[int, Drift]],
                colours: Mapping[str, str]) -> None:
    """One test trajectory's panels: the tracks of GT and of each estimator that has it (top), |drift| over time
    (bottom); an estimator without a colour of its own takes the next free one, in the same order in every panel."""
    reference = next(found[i] for found in tracks.values() if i in found)
    top.plot(reference.gt_track[:, 1], reference.gt_track[:, 0], color="k", lw=2.0, alpha=0.5, label="GT")
    others = iter(f"C{n}" for n in range(2, 10))
    for name, found in tracks.items():
        colour = colours.get(name) or next(others)
        if i in found:
            track = found[i].gt_track + found[i].drift
            top.plot(track[:, 1], track[:, 0], color=colour, lw=0.9, label=figure(name))
            bottom.plot(found[i].t, found[i].horizontal, color=colour, lw=1.0, label=figure(name))
    top.plot(0.0, 0.0, "o", color="k", ms=4)  # the start
    top.set_aspect("equal", adjustable="datalim")
    top.set(title=f"Test trajectory T{i}", xlabel="east [m]", ylabel="north [m]")
    bottom.set(xlabel="time [s]", ylabel="horizontal drift [m]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)


def tracks_figure(runs: pd.DataFrame, cfg: DictConfig, title: str) -> plt.Figure | None:
    """The tracks figure of a study's runs (one scenario): LS, KF, the learned validation pick; None without data."""
    predictions = predictions_of(track_runs(runs, cfg), cfg)
    if not predictions:
        print(f"note: {title}: no test predictions to draw the tracks from")
        return None
    ids = sorted({int(i) for frame in predictions.values() for i in frame["trajectory"].unique()})
    gts = report_gts(cfg, ids)
    if gts is None:
        return None
    check_times(predictions, gts)
    colours = {name: COLOURS[m] for m, name in reference_names(runs).items()}
    return drift_tracks_figure(predictions, gts, title, colours=colours)
