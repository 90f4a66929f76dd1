"""The drift score in the report (dvl_deeponet/navigation.py): the runs' nav metrics as table columns, a seed
ensemble's from its members' drift draws, the Pareto front of VRMSE and drift against LS, and the validation pick
(select=vrmse|drift|both|calibrated), and the covariance's scores (NLL, coverage, position consistency)."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
from omegaconf import DictConfig

from ..errors import ConfigError
from ..scoring.navigation import METRICS, ensemble_draws, navigation_metrics, navigation_table
from ..scoring.plots import plt
from .aggregate import number
from .escape import figure
from .runs import logged_draws
from .sentences import sentence, sentences

SUBSETS = {"test": "", "val": "val_"}  # a subset's prefix of the report's column names
# Report column -> the run metric: nav_drift_ratio <- test/nav/drift_ratio, val_nav_drift_ratio <- val/nav/...
NAV_COLUMNS = {f"{prefix}nav_{name}": f"metrics.{subset}/nav/{name}" for subset, prefix in SUBSETS.items()
               for name in METRICS}
# An estimator's covariance (scoring.uncertainty), NaN for one without: test/nll and the coverages reach the tables
# under their own names (aggregate strips metrics.test/); these get columns here.
UNCERTAINTY = {"consistency": "metrics.test/nav/consistency"} | {
    f"val_{name}": f"metrics.val/{metric}" for name, metric in (("nll", "nll"), ("coverage_68", "coverage_68"),
                                                                 ("coverage_95", "coverage_95"),
                                                                 ("consistency", "nav/consistency"),
                                                                 ("coverage_95_held_out", "coverage_95_held_out"))}
ADDED = NAV_COLUMNS | UNCERTAINTY  # what with_nav adds to the runs
COLUMN_OF = {metric.removeprefix("metrics."): column for column, metric in ADDED.items()}  # a run metric's column
# the tables' columns: the nav ones, then the covariance's
COLUMNS = {**NAV_COLUMNS, "nll": None, "coverage_68": None, "coverage_95": None, **UNCERTAINTY}
UNCERTAINTY_CELLS = ["NLL", "Coverage 68 / 95 %", "Consistency %"]
NOMINAL_95 = 95.45  # % inside the chi^2_3 95.4 % ellipsoid of a calibrated covariance
CALIBRATION_TOLERANCE = 5.0  # select=calibrated: validation 95 % coverage within this many points of NOMINAL_95
# What select=calibrated reads: the validation coverage of a scale not fitted on the epochs it covers (a run's
# recalibration makes its own validation coverage 95.4 % by construction; an ensemble's mixture is not refitted).
HELD_OUT = "val_coverage_95_held_out_mean"
SELECT = sentences()["nav"]["select"]  # select=<rule> -> how it picks, in the notes
# An LS run's own drift is the reference's up to float32 rounding (~1e-6 relative): it must count as "at most LS".
ROUNDING = 1e-4
# The Pareto figure's x axis: against LS's test VRMSE where LS runs, else (variant III) against full-beam LS on the
# drift score's draws, the reference the drift ratio uses there too.
XLABELS = {False: "test VRMSE ÷ LS (the table's ÷ LS)",
           True: "test VRMSE ÷ full-beam LS, same draws (test/nav/vrmse ÷ test/nav/ls_vrmse)"}
VALIDATION_CELLS = ["Val drift ÷ LS", "Val drift m (LS m)"]
POINT_COLUMNS = ["variant", "estimator", "ensemble", "xlabel", "x", "x_lo", "x_hi", "y", "y_lo", "y_hi"]  # point()


def validation_cells(means) -> dict[str, str]:
    """The validation table's drift cells of one estimator's means (over folds or splits): val drift ÷ LS, and the
    final drift in m beside LS's on the same draws (what select=both compares); '--' without a drift score."""
    metres = ("--" if pd.isna(means.get("val_nav_drift_final_m_mean")) else
              f"{means['val_nav_drift_final_m_mean']:.1f} ({means['val_nav_ls_drift_final_m_mean']:.1f})")
    return dict(zip(VALIDATION_CELLS, [number(means.get("val_nav_drift_ratio_mean"), 2), metres], strict=True))


def uncertainty_cells(means) -> dict[str, str]:
    """The test cells of an estimator's covariance (means over folds or splits): NLL, the 68.3 % and 95.4 % coverage,
    the position consistency; '--' for an estimator without one."""
    coverage = ("--" if pd.isna(means.get("coverage_95_mean")) else
                f"{means['coverage_68_mean']:.1f} / {means['coverage_95_mean']:.1f}")
    return dict(zip(UNCERTAINTY_CELLS, [number(means.get("nll_mean"), 2), coverage,
                                        number(means.get("consistency_mean"), 0)], strict=True))


def select_rule(cfg: DictConfig) -> str:
    """cfg.select (vrmse when unset); a ConfigError naming the option and its values unless it is one of SELECT."""
    rule = cfg.get("select") or "vrmse"
    if rule not in SELECT:
        raise ConfigError(f"select={rule}: expected one of {', '.join(SELECT)}")
    return str(rule)


def with_nav(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs with a column per nav and uncertainty metric (COLUMNS); NaN for runs logged before the drift score and
    for estimators without a covariance."""
    missing = pd.Series(np.nan, index=runs.index)
    return runs.assign(**{column: runs.get(metric, missing).astype(float) for column, metric in ADDED.items()})


def ensemble_nav(run_ids: list[str], tmp: str, cfg: DictConfig) -> tuple[dict[str, float], str]:
    """A seed ensemble's nav columns (<column>_mean) from its members' drift draws (navigation.ensemble_draws: their
    mean prediction on the same draws); ({}, why) when some member has none or they differ, ({}, '') when none has."""
    frames = [logged_draws(run_id, tmp, cfg) for run_id in run_ids]
    if all(frame is None for frame in frames):
        return {}, ""  # runs logged before the drift score: '--', nothing to say
    if any(frame is None for frame in frames):
        return {}, "a member has no drift draws (drift_draws.csv.gz)"
    try:
        draws = ensemble_draws(frames)
    except ValueError as err:
        return {}, str(err)
    metrics = navigation_metrics(navigation_table(draws), draws)
    return {f"{COLUMN_OF[key]}_mean": value for key, value in metrics.items() if key in COLUMN_OF}, ""


def over_rows(rows: pd.DataFrame, every: bool) -> dict[str, float]:
    """The nav columns' means over one estimator's folds or splits: NaN unless every row has the score (a mean over
    some folds would pass for all) and, for validation, unless the estimator ran every fold (every)."""
    means = {}
    for column in COLUMNS:
        values = rows.get(f"{column}_mean", pd.Series(np.nan, rows.index)).astype(float)
        scored = values.notna().all() and (every or not column.startswith("val_"))
        means[f"{column}_mean"] = float(values.mean()) if scored and len(values) else np.nan
    return means


def pareto_front(x, y) -> np.ndarray:
    """Which points no other beats on both (lower is better: another at most as high on both, lower on one);
    a point without both values is never on the front and beats none."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    scored = np.isfinite(x) & np.isfinite(y)
    # [i, j]: point j at least as good as point i on both and better on one
    beats = (x[None, :] <= x[:, None]) & (y[None, :] <= y[:, None]) & ((x[None, :] < x[:, None])
                                                                       | (y[None, :] < y[:, None]))
    return scored & ~(beats & scored[None, :]).any(axis=1)


def pick(scores: pd.DataFrame, rule: str) -> tuple[object, str]:
    """The validation pick under `rule` (SELECT) from one row of validation means per estimator (val_vrmse_mean,
    val_nav_drift_ratio_mean, val_nav_drift_final_m_mean, val_nav_ls_drift_final_m_mean; HELD_OUT for
    select=calibrated, which refuses a coverage more than 5 points off 95.4 % before choosing as both): (its label, '');
    (None, why) when no estimator qualifies. No test score is read."""
    score = scores["val_nav_drift_ratio_mean" if rule == "drift" else "val_vrmse_mean"].astype(float)
    if rule == "calibrated":  # a covariance whose validation 95 % coverage is off by more than 5 points: refused
        coverage = scores.get(HELD_OUT, pd.Series(np.nan, scores.index)).astype(float)
        score = score.where((coverage - NOMINAL_95).abs() <= CALIBRATION_TOLERANCE)
    if rule in ("both", "calibrated"):
        drift, ls = scores["val_nav_drift_final_m_mean"], scores["val_nav_ls_drift_final_m_mean"]
        score = score.where(drift <= ls * (1 + ROUNDING))  # no drift score (NaN): does not qualify
    score = score.dropna()
    if len(score):
        return score.idxmin(), ""
    if rule == "vrmse":
        return None, sentence("nav.no_pick.vrmse")
    if rule == "calibrated" and scores.get(HELD_OUT, pd.Series(dtype=float)).isna().all():
        return None, sentence("nav.no_pick.uncalibrated")
    if scores["val_nav_drift_ratio_mean"].isna().all():
        return None, sentence("nav.no_pick.unscored")
    return None, sentence("nav.no_pick.drifts")


def rule_note(rule: str, over: str) -> str:
    """The notes' line on how the validation pick is made.

    Args:
        rule: the select rule (SELECT).
        over: what the means are over: 'folds' or 'splits'.

    Returns:
        The sentence nav.rule of notes.yaml.
    """
    return sentence("nav.rule", rule=rule, how=SELECT[rule], over=over)


def drift_note(how: str) -> str:
    """The notes' definition of the drift score's columns.

    Args:
        how: how a table takes the test drift ratio over its runs, e.g. 'mean over the folds of the mean over seeds'.

    Returns:
        The sentence nav.drift_score of notes.yaml.
    """
    return sentence("nav.drift_score", how=how)


def figure_note(name: str, centre: str, over: str) -> str:
    """The notes' line on a study's Pareto figure (pareto_figure).

    Args:
        name: its file name.
        centre: what a point is, e.g. 'LOTO mean'.
        over: what its whiskers span: 'folds' or 'splits'.

    Returns:
        The sentence nav.pareto_figure of notes.yaml.
    """
    return sentence("nav.pareto_figure", figure=name, centre=centre, over=over)


def chosen_drift(row: pd.Series) -> str:
    """'; its mean validation drift 1.20 × LS (12.3 m, LS 10.2 m)' for a pick's note; '' without a drift score."""
    if pd.isna(row.get("val_nav_drift_ratio_mean")):
        return ""
    return sentence("nav.chosen_drift", ratio=row["val_nav_drift_ratio_mean"], metres=row["val_nav_drift_final_m_mean"],
                    ls_metres=row["val_nav_ls_drift_final_m_mean"])


def spread(values: pd.Series, centre: float | None = None) -> tuple[float, float, float]:
    """(centre, least, largest) of one estimator's values over its folds or splits; centre: their mean if None;
    all NaN unless every value is there."""
    values = values.astype(float)
    if values.isna().any() or not len(values) or (centre is not None and pd.isna(centre)):
        return np.nan, np.nan, np.nan
    return (float(values.mean()) if centre is None else float(centre)), float(values.min()), float(values.max())


def point(variant: str, estimator: str, ensemble: bool, x: tuple, y: tuple, xlabel: str) -> dict:
    """One estimator's point of the Pareto figure: (centre, least, largest) on both axes."""
    return {"variant": variant, "estimator": estimator, "ensemble": ensemble, "xlabel": xlabel,
            **dict(zip(["x", "x_lo", "x_hi"], x, strict=True)), **dict(zip(["y", "y_lo", "y_hi"], y, strict=True))}


def front_notes(points: pd.DataFrame) -> list[str]:
    """Per scenario, the estimators on the Pareto front of test VRMSE ÷ LS and drift ÷ LS."""
    notes = []
    for variant, rows in points.dropna(subset=["x", "y"]).groupby("variant", sort=False):
        front = rows[pareto_front(rows["x"], rows["y"])].sort_values("x")
        notes.append(sentence("nav.front", variant=variant,
                              front="; ".join(f"{r.estimator} ({r.x:.2f}, {r.y:.2f})" for r in front.itertuples())))
    return notes


def pareto_figure(points: pd.DataFrame, title: str) -> plt.Figure | None:
    """Test VRMSE ÷ LS against drift ÷ LS, one point per estimator (whiskers: least to largest; seed ensembles hollow,
    in their estimator's colour), the Pareto front as a step line, LS's 1 dashed; one panel per scenario; None
    without a point to draw (runs logged before the drift score)."""
    points = points.dropna(subset=["x", "y"])
    if points.empty:
        return None
    variants = list(dict.fromkeys(points["variant"]))
    fig, axes = plt.subplots(1, len(variants), figsize=(6.4 * len(variants), 6.4), layout="constrained",
                             squeeze=False)
    bases = list(dict.fromkeys(points["estimator"].str.replace(r" ensemble \(.*\)$", "", regex=True)))
    for ax, variant in zip(axes[0], variants, strict=True):
        rows = points[points["variant"] == variant].reset_index(drop=True)
        for _, row in rows.iterrows():
            base = bases.index(re.sub(r" ensemble \(.*\)$", "", row["estimator"]))
            colour = f"C{base % 10}"
            ax.errorbar(row["x"], row["y"], xerr=[[max(row["x"] - row["x_lo"], 0)], [max(row["x_hi"] - row["x"], 0)]],
                        yerr=[[max(row["y"] - row["y_lo"], 0)], [max(row["y_hi"] - row["y"], 0)]],
                        fmt="D" if row["ensemble"] else "os^v<>"[base // 10 % 6], color=colour,
                        mfc="none" if row["ensemble"] else colour, ms=6, capsize=2, lw=0.8,
                        label=figure(row["estimator"]))
        front = rows[pareto_front(rows["x"], rows["y"])].sort_values("x")
        ax.step(front["x"], front["y"], where="post", color="k", lw=1.2, zorder=0, label="Pareto front")
        ax.plot(front["x"], front["y"], "o", ms=12, mfc="none", mec="k", lw=0)
        ax.axvline(1.0, color="grey", ls="--", lw=0.8)
        ax.axhline(1.0, color="grey", ls="--", lw=0.8)
        log_scale(ax, rows[["x_lo", "x_hi", "y_lo", "y_hi", "x", "y"]].to_numpy(dtype=float))
        ax.set(xlabel=rows["xlabel"].iloc[0], ylabel="test drift ÷ LS (full-beam LS, same draws)",
               title=figure(f"Scenario {variant}"))
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    fig.suptitle(title)
    return fig


def log_scale(ax: plt.Axes, values: np.ndarray) -> None:
    """Log axes, ticks at 1, 2, 5 × 10^k written plainly, where the ratios span more than 5×: a network that drifts
    30× as far as LS would squash the rest against LS's 1 on a linear axis."""
    if np.nanmax(values) <= 5 * np.nanmin(values):
        return
    ax.set(xscale="log", yscale="log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        axis.set_minor_formatter(NullFormatter())
