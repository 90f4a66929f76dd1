"""The beyond study's figures: test VRMSE per split and estimator against LS and the target, the Pareto figure of
VRMSE and drift against LS, and each scenario's dead-reckoned test tracks."""

from __future__ import annotations

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ...scoring.plots import plt
from .. import nav
from ..escape import figure
from ..reliability import reliability_figures
from ..scenarios import scenarios_in
from ..specs import UNRANKED, display, ranks
from ..tracks import tracks_figure
from .beyond_numbers import NO_TARGET, TARGETS, beyond_rows, beyond_splits, target_text

HALF_BAR = 0.45  # LS's and the target's lines span each split's place on the x axis, less a gap


def beyond_figures(table: pd.DataFrame, points: pd.DataFrame, runs: pd.DataFrame,
                   cfg: DictConfig) -> dict[str, plt.Figure | None]:
    """Every figure of the study.

    Args:
        table: the rows of beyond_numbers.beyond_table.
        points: the Pareto figure's points (beyond_points).
        runs: the study's runs, whose predictions the tracks draw.
        cfg: the report's config (the data for the tracks, the store).

    Returns:
        File name -> figure: fig_beyond.png, fig_beyond_pareto.png (None without a drift score),
        fig_tracks_<scenario>.png per scenario with runs and fig_beyond_reliability_<scenario>.png (None where no
        estimator of the scenario has a covariance).
    """
    figures = {"fig_beyond.png": beyond_figure(table, ranks(runs, "beyond")),
               "fig_beyond_pareto.png": nav.pareto_figure(points, "Beyond the paper: test VRMSE against drift, both ÷ "
                                                                  "LS (means over the splits; lower left is better)")}
    for variant in scenarios_in(runs["tags.variant"]):
        figures[f"fig_tracks_{variant}.png"] = tracks_figure(runs[runs["tags.variant"] == variant], cfg,
                                                             f"Scenario {variant}: dead-reckoned test tracks")
    return figures | reliability_figures(runs, cfg, "beyond")


def beyond_points(table: pd.DataFrame) -> pd.DataFrame:
    """Each estimator's point of the Pareto figure (nav.point).

    Args:
        table: the rows of beyond_numbers.beyond_table.

    Returns:
        Per scenario and estimator with runs: test VRMSE ÷ LS (nav.XLABELS) and drift ÷ LS, means over the splits,
        least to largest over them (nav.POINT_COLUMNS).
    """
    splits = beyond_splits(table)
    points = []
    for variant, estimator, rows, undefined in beyond_rows(table):
        if undefined:
            continue
        rows = rows.reindex(splits)
        full_beam = variant == "III" or table.loc[table["variant"] == variant, "ratio_ls"].isna().all()
        ratio = rows["nav_vrmse_mean"] / rows["nav_ls_vrmse_mean"] if full_beam else rows["ratio_ls"]
        points.append(nav.point(variant, estimator, (rows["kind"] == "ensemble").any(), nav.spread(ratio),
                                nav.spread(rows["nav_drift_ratio_mean"]), nav.XLABELS[bool(full_beam)]))
    return pd.DataFrame(points, columns=nav.POINT_COLUMNS)


def beyond_figure(table: pd.DataFrame, ranked: dict[str, float]) -> plt.Figure:
    """Test VRMSE per split and estimator, one panel per scenario, with LS and the scenario's target.

    Args:
        table: the rows of beyond_numbers.beyond_table.
        ranked: the models' ranks in these tables (specs.ranks); C<rank> is a model's colour, an unranked one's
            the next free.

    Returns:
        The figure: mean ± std over seeds as filled dots, seed ensembles as hollow diamonds.
    """
    splits = beyond_splits(table)
    variants = scenarios_in(table["variant"])
    fig, axes = plt.subplots(1, len(variants), figsize=(5.4 * len(variants), 5.2), layout="constrained",
                             squeeze=False)
    colours = _colours(list(dict.fromkeys(table["model"].dropna())), ranked)
    for ax, variant in zip(axes[0], variants, strict=True):
        _estimators(ax, table, variant, splits, colours)
        _reference(ax, table, variant, splits)
        ax.set(xticks=np.arange(len(splits)), xticklabels=[figure(s) for s in splits], xlabel="split",
               ylabel="test VRMSE [m/s]", title=f"Scenario {variant}")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.suptitle("Beyond the paper: test VRMSE per split (mean ± std over seeds; hollow: seed ensemble)")
    return fig


def _colours(models: list[str], ranked: dict[str, float]) -> dict[str, str]:
    """Each model's colour: C<rank> for a ranked one, the colours after the highest rank for the others in turn."""
    colours = {m: f"C{int(ranked[m])}" for m in models if ranked.get(m, UNRANKED) < UNRANKED}
    free = max((int(r) + 1 for r in ranked.values() if r < UNRANKED), default=0)
    return colours | {m: f"C{i}" for i, m in enumerate((m for m in models if m not in colours), free)}


def _estimators(ax: plt.Axes, table: pd.DataFrame, variant: str, splits: list[str], colours: dict[str, str]) -> None:
    """One scenario's estimators other than LS, side by side within each split."""
    x = np.arange(len(splits))
    shown = [(e, rows) for v, e, rows, undefined in beyond_rows(table)
             if v == variant and not undefined and not (rows["model"] == "ls").all()]
    width = 0.8 / max(len(shown), 1)
    for i, (estimator, rows) in enumerate(shown):
        rows = rows.reindex(splits)
        ensemble = (rows["kind"] == "ensemble").any()
        colour = colours[rows["model"].dropna().iloc[0]]
        ax.errorbar(x - 0.4 + width * (i + 0.5), rows["vrmse_mean"], yerr=None if ensemble else rows["vrmse_std"],
                    fmt="D" if ensemble else "o", mfc="none" if ensemble else colour, color=colour, capsize=3, ms=6,
                    label=figure(estimator))


def _reference(ax: plt.Axes, table: pd.DataFrame, variant: str, splits: list[str]) -> None:
    """One scenario's LS per split (dashed), its target (dotted), and a word where LS has no runs."""
    x = np.arange(len(splits))
    ls = table[(table["variant"] == variant) & (table["model"] == "ls") & (table["kind"] == "seeds")]
    ls = ls.dropna(subset=["vrmse_mean"]).set_index("split")["vrmse_mean"].reindex(splits)
    kind, threshold = TARGETS.get(variant, NO_TARGET)
    if ls.notna().any():
        ax.hlines(ls, x - HALF_BAR, x + HALF_BAR, colors="k", linestyles="--",
                  label=figure(f"{display(table, 'ls')} (reference)"))
        if kind == "ratio":  # the target is a ratio to this LS
            ax.hlines(ls * threshold, x - HALF_BAR, x + HALF_BAR, colors="C3", linestyles=":",
                      label=f"target {target_text(variant)}")
    if kind == "vrmse":
        ax.axhline(threshold, color="C3", ls=":", label=f"target {target_text(variant)}")
    if variant == "III" or ls.isna().all():
        ax.text(0.02, 0.98, "LS undefined (rank(H_p) < 3 at outages)" if variant == "III" else "no LS runs",
                transform=ax.transAxes, va="top", fontsize="small")
