"""Leave-one-trajectory-out: each estimator's test VRMSE on every held-out trajectory, its mean and worst, how
often it is worse than the Kalman filter and than LS, its drift against LS, and the estimator validation picks.
The notes' sentences are those of notes.yaml (section loto)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ...conf import LOTO_TRAJECTORIES
from ...scoring.plots import plt
from .. import nav
from ..aggregate import DRIFT, DRIFT_COLUMN, LS_UNDEFINED, aggregate, mean_std, number, seeds_text
from ..ensemble import ensemble_rows
from ..escape import figure
from ..reliability import reliability_figures
from ..runs import VAL_BEST, trajectory_ids
from ..scenarios import in_scenario_order, looked_up, ratio_cell, scenario_label, scenarios_in, setup_over_splits
from ..sentences import sentence
from ..specs import display, estimator_keys, trained
from ..study import Study, Tables

TRAJECTORIES = list(range(1, LOTO_TRAJECTORIES + 1))
REFERENCES = {"kf": "worse_kf", "ls": "worse_ls"}  # the reference estimators and the flag each one sets
# How the notes name the references in a pick's sentence.
REFERENCE_NAMES = [("kf", "worse_kf", "the Kalman filter"), ("ls", "worse_ls", "LS")]
DRIFT_TARGET = 0.5  # the drift target: <= 0.5 x the drift of LS on every test trajectory
FLAGS = [*REFERENCES.values(), "drift_half_ls"]
DRIFT_HALF = "Drift ≤ ½ LS"
NAV_CELLS = ["Drift ÷ LS", "Worst drift ÷ LS", "Final drift (m)"]  # the drift score's columns (nav.py)
PARETO = "fig_loto_pareto.png"


def _held_out(runs: pd.DataFrame) -> dict[str, int]:
    """Each fold's test trajectory: split name -> the one id of its params split/test (other splits left out)."""
    first = runs.drop_duplicates("tags.split")
    tests = {split: trajectory_ids(run_id, text, "split/test")
             for split, run_id, text in zip(first["tags.split"], first["run_id"], first["params.split/test"],
                                            strict=True)}
    return {split: ids[0] for split, ids in tests.items() if len(ids) == 1}


def _fold_rows(runs: pd.DataFrame, cfg: DictConfig) -> tuple[pd.DataFrame, list[str]]:
    """Per scenario, estimator and fold: test and validation VRMSE over seeds (and of each learned estimator's
    seed ensemble, an estimator of its own), the fold's KF and LS, worse or not; and notes on what an ensemble
    left out."""
    trajectory = _held_out(runs)
    runs = runs[runs["tags.split"].isin(list(trajectory))]
    runs = nav.with_nav(runs.assign(val_vrmse=runs[VAL_BEST]))
    table = aggregate(runs, ["vrmse", "val_vrmse", DRIFT, *nav.COLUMNS])  # runs logged before drift existed: NaN
    keys = estimator_keys(runs)
    table["estimator"] = [scenario_label(row, table, keys) for _, row in table.iterrows()]
    ensembles, problems = ensemble_rows(runs[trained(runs)], lambda row: scenario_label(row, table, keys), cfg)
    table = pd.concat([table.assign(ensemble=False), ensembles.assign(ensemble=True)], ignore_index=True)
    table["trajectory"] = table["split"].map(trajectory)
    table["kind"] = "fold"
    for model, flag in REFERENCES.items():
        reference = table[table["model"] == model].set_index(["variant", "trajectory"])["vrmse_mean"]
        table[f"{model}_vrmse"] = looked_up(reference, table, ["variant", "trajectory"])
        worse = pd.Series(table["vrmse_mean"] > table[f"{model}_vrmse"], dtype="boolean")
        table[flag] = worse.mask(table[f"{model}_vrmse"].isna() | (table["model"] == model))
    # The drift target: at most half the dead-reckoning drift of LS on the same trajectory.
    ls_drift = table[table["model"] == "ls"].set_index(["variant", "trajectory"])[f"{DRIFT}_mean"]
    reference = looked_up(ls_drift, table, ["variant", "trajectory"])
    half = pd.Series(table[f"{DRIFT}_mean"] <= DRIFT_TARGET * reference, dtype="boolean")
    table["drift_half_ls"] = half.mask(reference.isna() | table[f"{DRIFT}_mean"].isna() | (table["model"] == "ls"))
    return in_scenario_order(table, runs, e=table["estimator"], t=table["trajectory"]), problems


def _summary(variant: str, estimator: str, rows: pd.DataFrame, folds: list[str]) -> dict:
    """One estimator of one scenario over its folds: LOTO mean, worst trajectory, counts, validation score."""
    worst = rows.loc[rows["vrmse_mean"].idxmax()]
    every_fold = set(folds) <= set(rows["split"])  # a validation score needs every fold the scenario ran
    drift = nav.over_rows(rows, every_fold)
    drifts = rows["nav_drift_ratio_mean"].astype(float)
    drifted = drifts.idxmax() if pd.notna(drift["nav_drift_ratio_mean"]) else None  # the fold of the worst ratio
    return {
        "variant": variant, "estimator": estimator, "model": rows["model"].iloc[0], "window": rows["window"].iloc[0],
        "ensemble": bool(rows["ensemble"].iloc[0]),
        "split": "mean", "kind": "mean", "n": int(rows["n"].min()), "seeds": seeds_text(rows["n"]), "folds": len(rows),
        "vrmse_mean": rows["vrmse_mean"].mean(), "worst_trajectory": int(worst["trajectory"]),
        "worst_vrmse": worst["vrmse_mean"],
        **{f"{flag}_count": rows[flag].sum() for flag in FLAGS},
        **{f"{flag}_of": rows[flag].notna().sum() for flag in FLAGS},
        "val_vrmse_mean": rows["val_vrmse_mean"].mean() if every_fold else np.nan,
        f"{DRIFT}_mean": rows[f"{DRIFT}_mean"].mean(),
        **drift, "worst_drift_trajectory": np.nan if drifted is None else int(rows.loc[drifted, "trajectory"]),
        "worst_drift_ratio": np.nan if drifted is None else drifts[drifted],
        "setup": setup_over_splits(rows),
    }


def loto_table(runs: pd.DataFrame, cfg: DictConfig) -> tuple[pd.DataFrame, list[str]]:
    """The study's numbers (table.csv).

    Args:
        runs: the study's FINISHED runs (report.runs.find_runs).
        cfg: the report's config (tracking_uri for the artifacts, select for the pick).

    Returns:
        The fold rows, then one 'mean' row per scenario and estimator with its ratio to LS and the validation pick;
        and the notes on what an ensemble left out.
    """
    table, problems = _fold_rows(runs, cfg)
    means = []
    for variant, of_variant in table.groupby("variant", sort=False):
        folds = sorted(set(of_variant["split"]))
        means += [_summary(variant, estimator, rows, folds)
                  for estimator, rows in of_variant.groupby("estimator", sort=False)]
        if variant == "III":  # LS never runs there: say why instead of leaving it out
            means.append({"variant": variant, "estimator": display(table, "ls"), "model": "ls", "split": "mean",
                          "kind": "mean", "ensemble": False, "n": 0, "note": f"undefined: {LS_UNDEFINED}"})
    means = pd.DataFrame(means)
    ls = means[means["model"] == "ls"].set_index("variant")["vrmse_mean"]
    means["ratio_ls"] = means["vrmse_mean"] / means["variant"].map(ls)  # NaN under III: no LS there
    means["picked"] = False
    rule = nav.select_rule(cfg)
    for _, of_variant in means.groupby("variant", sort=False):
        chosen, _ = nav.pick(of_variant.set_index("estimator"), rule)  # validation columns only
        means.loc[of_variant.index, "picked"] = of_variant["estimator"] == chosen
    table = pd.concat([table, means], ignore_index=True)
    integers = ("trajectory", "worst_trajectory", "worst_drift_trajectory")
    return table.astype({c: "Int64" for c in integers if c in table}), problems


def _estimators_of(table: pd.DataFrame) -> Iterator[tuple[str, str, pd.DataFrame, pd.Series]]:
    """(variant, estimator, its fold rows by trajectory, its mean row) in the table's order."""
    means = table[table["kind"] == "mean"].set_index(["variant", "estimator"])
    folds = table[table["kind"] == "fold"]
    for (variant, estimator), mean in means.iterrows():
        rows = folds[(folds["variant"] == variant) & (folds["estimator"] == estimator)]
        yield variant, estimator, rows.set_index("trajectory"), mean


def _count(mean: pd.Series, flag: str, variant: str, model: str) -> str:
    """'2 / 13': trajectories worse than the reference of `flag`; '--' for the reference itself."""
    if flag in ("worse_ls", "drift_half_ls") and variant == "III":
        return "undefined (no LS)"
    if mean["model"] == model or not mean.get(f"{flag}_of") or pd.isna(mean.get(f"{flag}_of")):
        return "--"
    return f"{int(mean[f'{flag}_count'])} / {int(mean[f'{flag}_of'])}"


def _fold_cell(row: pd.Series, key: str) -> str:
    """One fold's score: mean ± std over seeds, or an ensemble's single value (its members' mean prediction)."""
    return number(row[f"{key}_mean"], 3) if bool(row.get("ensemble", False)) else mean_std(row, key)


def loto_display(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The study's two tables as text cells.

    Args:
        table: the rows of loto_table.

    Returns:
        The test table (VRMSE per held-out trajectory, mean, ratio to LS, worst, counts, drift) and the validation
        table (validation VRMSE per fold, its mean, the validation drift), one row per estimator of each scenario.
    """
    test, validation = [], []
    for variant, estimator, rows, mean in _estimators_of(table):
        name = {"Scenario": variant, "Estimator": estimator}
        if str(mean.get("note", "")).startswith("undefined"):
            test.append(name | _undefined_cells())
            continue
        test.append(name | _test_cells(variant, rows, mean))
        validation.append(name | _validation_cells(rows, mean))
    return pd.DataFrame(test), pd.DataFrame(validation)


def _undefined_cells() -> dict[str, str]:
    """The test row of an estimator that cannot run in its scenario (LS under III)."""
    return (dict.fromkeys([f"T{i}" for i in TRAJECTORIES], "undefined")
            | dict.fromkeys(["LOTO mean", "÷ LS", "Worst", "Worse than KF", "Worse than LS", DRIFT_COLUMN,
                             DRIFT_HALF, *NAV_CELLS, *nav.UNCERTAINTY_CELLS], "undefined")
            | {"Setup": "--"})


def _test_cells(variant: str, rows: pd.DataFrame, mean: pd.Series) -> dict[str, str]:
    """One estimator's test row after its name."""
    cells = {f"T{i}": _fold_cell(rows.loc[i], "vrmse") if i in rows.index else "--" for i in TRAJECTORIES}
    cells["LOTO mean"] = number(mean["vrmse_mean"], 3)
    cells["÷ LS"] = ratio_cell(mean, variant)
    cells["Worst"] = f"T{int(mean['worst_trajectory'])} ({mean['worst_vrmse']:.3f})"
    cells["Worse than KF"] = _count(mean, "worse_kf", variant, "kf")
    cells["Worse than LS"] = _count(mean, "worse_ls", variant, "ls")
    cells[DRIFT_COLUMN] = number(mean[f"{DRIFT}_mean"], 2)
    cells[DRIFT_HALF] = _count(mean, "drift_half_ls", variant, "ls")
    cells |= _nav_cells(mean)
    cells |= nav.uncertainty_cells(mean)
    cells["Setup"] = mean["setup"]
    return cells


def _validation_cells(rows: pd.DataFrame, mean: pd.Series) -> dict[str, str]:
    """One estimator's validation row after its name: fold Li validates on the trajectories before i
    (conf/split/loto.yaml), hence the columns L<i>; the drift cells are means over the folds."""
    cells = {f"L{i}": _fold_cell(rows.loc[i], "val_vrmse") if i in rows.index else "--" for i in TRAJECTORIES}
    cells["Mean over folds"] = number(mean["val_vrmse_mean"], 3)
    return cells | nav.validation_cells(mean)


def _nav_cells(mean: pd.Series) -> dict[str, str]:
    """The drift score's test cells of one estimator: mean drift ÷ LS over the folds, the worst fold's, the mean final
    drift in m ('--' for runs logged before the score)."""
    worst = ("--" if pd.isna(mean.get("worst_drift_ratio")) else
             f"T{int(mean['worst_drift_trajectory'])} ({mean['worst_drift_ratio']:.2f})")
    return dict(zip(NAV_CELLS, [number(mean["nav_drift_ratio_mean"], 2), worst,
                                number(mean["nav_drift_final_m_mean"], 1)], strict=True))


def loto_notes(table: pd.DataFrame, rule: str = "vrmse") -> list[str]:
    """The notes under the study's tables.

    Args:
        table: the rows of loto_table.
        rule: how validation picks (select=vrmse|drift|both, nav.SELECT).

    Returns:
        The definitions, the folds the runs cover where not all, per scenario the estimator validation picks and how
        it fares on the held-out trajectories (or why there is no pick), and how the pick is made.
    """
    folds = table[table["kind"] == "fold"]
    notes = [sentence("loto.folds"), sentence("loto.means", ls_undefined=LS_UNDEFINED), sentence("loto.ensemble"),
             sentence("loto.drift_score", drift_score=nav.drift_note(sentence("loto.drift_score_over"))),
             sentence("loto.drift", drift_column=DRIFT_COLUMN, drift_half=DRIFT_HALF, target=DRIFT_TARGET)]
    covered = folds.drop_duplicates("trajectory").sort_values("trajectory")
    if list(covered["trajectory"]) != TRAJECTORIES:
        notes.append(sentence("loto.coverage", folds=", ".join(covered["split"])))
    for variant, of_variant in table[table["kind"] == "mean"].groupby("variant", sort=False):
        chosen = of_variant[of_variant["picked"].astype(bool)]
        notes.append(_chosen_line(variant, chosen.iloc[0]) if len(chosen) else sentence(
            "loto.no_pick", variant=variant, rule=rule, why=nav.pick(of_variant.set_index("estimator"), rule)[1]))
    return [*notes, sentence("loto.validation", rule=nav.rule_note(rule, "folds"))]


def _chosen_line(variant: str, mean: pd.Series) -> str:
    """The notes' sentence on a scenario's validation pick: its validation scores, then its test scores.

    Args:
        variant: the scenario.
        mean: the pick's mean row (loto_table).

    Returns:
        The sentence loto.chosen of notes.yaml.
    """
    ratio = "" if variant == "III" or mean["model"] == "ls" else f" ({mean['ratio_ls']:.2f} × LS)"
    worse = [sentence("loto.chosen_than", reference=name, count=_count(mean, flag, variant, model))
             for model, flag, name in REFERENCE_NAMES
             if mean["model"] != model and not (model == "ls" and variant == "III")]
    # Nothing to compare with: the filter under III, where LS does not run.
    worse = sentence("loto.chosen_worse", comparisons=" and ".join(worse)) if worse else ""
    drift = ("" if pd.isna(mean["nav_drift_ratio_mean"]) else
             sentence("loto.chosen_test_drift", ratio=mean["nav_drift_ratio_mean"],
                      worst=int(mean["worst_drift_trajectory"]), worst_ratio=mean["worst_drift_ratio"]))
    return sentence("loto.chosen", variant=variant, estimator=mean["estimator"], val_vrmse=mean["val_vrmse_mean"],
                    val_drift=nav.chosen_drift(mean), vrmse=mean["vrmse_mean"], ratio=ratio, worse=worse,
                    worst=int(mean["worst_trajectory"]), worst_vrmse=mean["worst_vrmse"], test_drift=drift)


def loto_figure(table: pd.DataFrame) -> plt.Figure:
    """Test VRMSE per held-out trajectory and estimator, one panel per scenario.

    Args:
        table: the rows of loto_table.

    Returns:
        The figure: mean ± std over seeds at each trajectory, the estimators side by side.
    """
    folds = table[(table["kind"] == "fold")]
    variants = scenarios_in(folds["variant"])
    fig, axes = plt.subplots(len(variants), 1, figsize=(10, 3.6 * len(variants)), layout="constrained",
                             squeeze=False)
    for ax, variant in zip(axes[:, 0], variants, strict=True):
        shown = list(folds[folds["variant"] == variant].groupby("estimator", sort=False))
        for i, (estimator, rows) in enumerate(shown):
            ax.errorbar(rows["trajectory"] + 0.6 * (i / max(len(shown) - 1, 1) - 0.5), rows["vrmse_mean"],
                        yerr=rows["vrmse_std"], fmt="o", ms=4, capsize=2, label=figure(estimator))
        ax.set(xticks=TRAJECTORIES, xticklabels=[f"T{i}" for i in TRAJECTORIES], ylabel="test VRMSE [m/s]",
               title=f"Scenario {variant}")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize="x-small", ncol=3)
    fig.suptitle("Leave-one-trajectory-out: test VRMSE of each held-out trajectory")
    return fig


def loto_points(table: pd.DataFrame) -> pd.DataFrame:
    """Each estimator's point of the Pareto figure (nav.point).

    Args:
        table: the rows of loto_table.

    Returns:
        Per scenario and estimator with runs: test VRMSE ÷ LS (nav.XLABELS) and drift ÷ LS, its LOTO values, least
        to largest over its folds.
    """
    means = table[table["kind"] == "mean"]
    full_beam = {v: v == "III" or rows["ratio_ls"].isna().all() for v, rows in means.groupby("variant")}
    points = []
    for variant, estimator, rows, mean in _estimators_of(table):
        if rows.empty:  # LS under III: no runs
            continue
        if full_beam[variant]:
            x = nav.spread(rows["nav_vrmse_mean"] / rows["nav_ls_vrmse_mean"],
                           mean["nav_vrmse_mean"] / mean["nav_ls_vrmse_mean"])
        else:
            x = nav.spread(rows["vrmse_mean"] / rows["ls_vrmse"], mean["ratio_ls"])
        y = nav.spread(rows["nav_drift_ratio_mean"], mean["nav_drift_ratio_mean"])
        points.append(nav.point(variant, estimator, bool(mean["ensemble"]), x, y, nav.XLABELS[full_beam[variant]]))
    return pd.DataFrame(points, columns=nav.POINT_COLUMNS)


def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
    """The study's tables, notes and figures.

    Args:
        runs: the study's FINISHED runs (report.runs.find_runs).
        cfg: the report's config.

    Returns:
        The numbers, the per-trajectory test table's cells, the notes with the picks (then what an ensemble left
        out), the figures, and the validation table.
    """
    rule = nav.select_rule(cfg)
    numbers, problems = loto_table(runs, cfg)
    cells, validation = loto_display(numbers)
    points = loto_points(numbers)
    figures = {"fig_loto.png": loto_figure(numbers),
               PARETO: nav.pareto_figure(points, "Leave-one-trajectory-out: test VRMSE against drift, both ÷ LS "
                                                 "(LOTO means; lower left is better)")}
    figures |= reliability_figures(runs, cfg, "loto")
    notes = [*loto_notes(numbers, rule), *nav.front_notes(points)]
    if figures[PARETO] is not None:
        notes.append(nav.figure_note(PARETO, "LOTO mean", "folds"))
    return Tables(numbers, cells, [*notes, *problems], figures,
                  [("Validation VRMSE per fold (the pick uses these only)", validation)])


LOTO = Study("loto", "Leave-one-trajectory-out: test VRMSE of every held-out trajectory", build, order=110)
