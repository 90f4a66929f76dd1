"""Leave-one-trajectory-out: each estimator's test VRMSE on every held-out trajectory, its mean and worst, how
often it is worse than the Kalman filter and than LS, its drift against LS, and the estimator validation picks."""

from __future__ import annotations

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ...conf import LOTO_TRAJECTORIES
from ...scoring.plots import plt
from .. import nav
from ..aggregate import DRIFT, DRIFT_COLUMN, LS_UNDEFINED, aggregate, mean_std, number, seeds_text
from ..ensemble import ensemble_rows
from ..escape import figure
from ..runs import trajectory_ids, validation_minimum
from ..specs import display, estimator_keys, rank_of, ranks, trained
from ..study import Study, Tables
from .beyond import SCENARIOS, beyond_label, setup_over_splits

TRAJECTORIES = list(range(1, LOTO_TRAJECTORIES + 1))
REFERENCES = {"kf": "worse_kf", "ls": "worse_ls"}  # the reference estimators and the flag each one sets
DRIFT_TARGET = 0.5  # the drift target: <= 0.5 x the drift of LS on every test trajectory
FLAGS = [*REFERENCES.values(), "drift_half_ls"]
DRIFT_HALF = "Drift ≤ ½ LS"
NAV_CELLS = ["Drift ÷ LS", "Worst drift ÷ LS", "Final drift (m)"]  # the drift score's columns (nav.py)


def held_out(runs: pd.DataFrame) -> dict[str, int]:
    """Each fold's test trajectory: split name -> the one id of its params split/test (other splits left out)."""
    first = runs.drop_duplicates("tags.split")
    tests = {split: trajectory_ids(run_id, text, "split/test")
             for split, run_id, text in zip(first["tags.split"], first["run_id"], first["params.split/test"],
                                            strict=True)}
    return {split: ids[0] for split, ids in tests.items() if len(ids) == 1}


def fold_rows(runs: pd.DataFrame, cfg: DictConfig) -> tuple[pd.DataFrame, list[str]]:
    """Per scenario, estimator and fold: test and validation VRMSE over seeds (and of each learned estimator's
    seed ensemble, an estimator of its own), the fold's KF and LS, worse or not; and notes on what an ensemble
    left out."""
    trajectory = held_out(runs)
    runs = runs[runs["tags.split"].isin(list(trajectory))]
    runs = nav.with_nav(runs.assign(val_vrmse=validation_minimum(runs, cfg)))
    table = aggregate(runs, ["vrmse", "val_vrmse", DRIFT, *nav.COLUMNS])  # runs logged before drift existed: NaN
    keys = estimator_keys(runs)
    table["estimator"] = [beyond_label(row, table, keys) for _, row in table.iterrows()]
    ensembles, problems = ensemble_rows(runs[trained(runs)], lambda row: beyond_label(row, table, keys), cfg)
    table = pd.concat([table.assign(ensemble=False), ensembles.assign(ensemble=True)], ignore_index=True)
    table["trajectory"] = table["split"].map(trajectory)
    table["kind"] = "fold"
    for model, flag in REFERENCES.items():
        reference = table[table["model"] == model].set_index(["variant", "trajectory"])["vrmse_mean"]
        table[f"{model}_vrmse"] = [reference.get(key, np.nan)
                                   for key in zip(table["variant"], table["trajectory"], strict=True)]
        worse = pd.Series(table["vrmse_mean"] > table[f"{model}_vrmse"], dtype="boolean")
        table[flag] = worse.mask(table[f"{model}_vrmse"].isna() | (table["model"] == model))
    # The drift target: at most half the dead-reckoning drift of LS on the same trajectory.
    ls_drift = table[table["model"] == "ls"].set_index(["variant", "trajectory"])[f"{DRIFT}_mean"]
    reference = pd.Series([ls_drift.get(key, np.nan) for key in zip(table["variant"], table["trajectory"],
                                                                     strict=True)], index=table.index)
    half = pd.Series(table[f"{DRIFT}_mean"] <= DRIFT_TARGET * reference, dtype="boolean")
    table["drift_half_ls"] = half.mask(reference.isna() | table[f"{DRIFT}_mean"].isna() | (table["model"] == "ls"))
    order = pd.DataFrame({"v": table["variant"].map(lambda v: SCENARIOS.index(v) if v in SCENARIOS else 9),
                          "m": rank_of(table["model"], ranks(runs, "beyond")), "e": table["estimator"],
                          "t": table["trajectory"]})
    return table.loc[order.sort_values(["v", "m", "e", "t"], kind="stable").index].reset_index(drop=True), problems


def summary(variant: str, estimator: str, rows: pd.DataFrame, folds: list[str]) -> dict:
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
    """The fold rows, then one 'mean' row per scenario and estimator with its ratio to LS and the validation pick;
    and the notes of fold_rows."""
    table, problems = fold_rows(runs, cfg)
    means = []
    for variant, of_variant in table.groupby("variant", sort=False):
        folds = sorted(set(of_variant["split"]))
        means += [summary(variant, estimator, rows, folds)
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


def estimators_of(table: pd.DataFrame):
    """(variant, estimator, its fold rows by trajectory, its mean row) in the table's order."""
    means = table[table["kind"] == "mean"].set_index(["variant", "estimator"])
    folds = table[table["kind"] == "fold"]
    for (variant, estimator), mean in means.iterrows():
        rows = folds[(folds["variant"] == variant) & (folds["estimator"] == estimator)]
        yield variant, estimator, rows.set_index("trajectory"), mean


def count(mean: pd.Series, flag: str, variant: str, model: str) -> str:
    """'2 / 13': trajectories worse than the reference of `flag`; '--' for the reference itself."""
    if flag in ("worse_ls", "drift_half_ls") and variant == "III":
        return "undefined (no LS)"
    if mean["model"] == model or not mean.get(f"{flag}_of") or pd.isna(mean.get(f"{flag}_of")):
        return "--"
    return f"{int(mean[f'{flag}_count'])} / {int(mean[f'{flag}_of'])}"


def fold_cell(row: pd.Series, key: str) -> str:
    """One fold's score: mean ± std over seeds, or an ensemble's single value (its members' mean prediction)."""
    return number(row[f"{key}_mean"], 3) if bool(row.get("ensemble", False)) else mean_std(row, key)


def loto_display(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The test table (VRMSE per held-out trajectory, mean, ratio to LS, worst, counts) and the validation table."""
    test, validation = [], []
    for variant, estimator, rows, mean in estimators_of(table):
        undefined = str(mean.get("note", "")).startswith("undefined")
        cells = {"Scenario": variant, "Estimator": estimator}
        for i in TRAJECTORIES:
            cells[f"T{i}"] = ("undefined" if undefined else fold_cell(rows.loc[i], "vrmse") if i in rows.index
                              else "--")
        if undefined:
            test.append(cells | dict.fromkeys(["LOTO mean", "÷ LS", "Worst", "Worse than KF", "Worse than LS",
                                               DRIFT_COLUMN, DRIFT_HALF, *NAV_CELLS], "undefined")
                        | {"Setup": "--"})
            continue
        cells["LOTO mean"] = number(mean["vrmse_mean"], 3)
        cells["÷ LS"] = ("undefined (no LS)" if variant == "III" else "1 (reference)" if mean["model"] == "ls"
                         else number(mean["ratio_ls"], 2))
        cells["Worst"] = f"T{int(mean['worst_trajectory'])} ({mean['worst_vrmse']:.3f})"
        cells["Worse than KF"] = count(mean, "worse_kf", variant, "kf")
        cells["Worse than LS"] = count(mean, "worse_ls", variant, "ls")
        cells[DRIFT_COLUMN] = number(mean[f"{DRIFT}_mean"], 2)
        cells[DRIFT_HALF] = count(mean, "drift_half_ls", variant, "ls")
        cells |= nav_cells(mean)
        cells["Setup"] = mean["setup"]
        test.append(cells)
        cells = {"Scenario": variant, "Estimator": estimator}
        for i in TRAJECTORIES:
            cells[f"L{i}"] = fold_cell(rows.loc[i], "val_vrmse") if i in rows.index else "--"  # conf/split/loto.yaml
        cells["Mean over folds"] = number(mean["val_vrmse_mean"], 3)
        validation.append(cells | nav.validation_cells(mean))  # means over the folds
    return pd.DataFrame(test), pd.DataFrame(validation)


def nav_cells(mean: pd.Series) -> dict[str, str]:
    """The drift score's test cells of one estimator: mean drift ÷ LS over the folds, the worst fold's, the mean final
    drift in m ('--' for runs logged before the score)."""
    worst = ("--" if pd.isna(mean.get("worst_drift_ratio")) else
             f"T{int(mean['worst_drift_trajectory'])} ({mean['worst_drift_ratio']:.2f})")
    return dict(zip(NAV_CELLS, [number(mean["nav_drift_ratio_mean"], 2), worst,
                                number(mean["nav_drift_final_m_mean"], 1)], strict=True))


def loto_notes(table: pd.DataFrame, rule: str = "vrmse") -> list[str]:
    """Definitions, then per scenario the estimator validation picks (select=`rule`) and how it fares on the held-out
    trajectories."""
    folds = table[table["kind"] == "fold"]
    notes = [
        "Leave-one-trajectory-out: fold Li tests on trajectory i, selects (checkpoint epoch, the Kalman filter's "
        "process noise) on the two trajectories before it, cyclically, and trains on the other ten "
        "(conf/split/loto.yaml). Ti: the test VRMSE (m/s) of fold Li, mean ± std over seeds (the value alone for "
        "one run: LS and the Kalman filter are model-based and run once, seed 0).",
        "LOTO mean: the mean over the held-out trajectories of those means; ÷ LS: its ratio to the LOTO mean of "
        "least squares of the same scenario (undefined under variant III: " + LS_UNDEFINED + "). Worst: the "
        "trajectory with the highest VRMSE. Worse than KF / LS: on how many trajectories the mean VRMSE is above "
        "that of the Kalman filter / LS of the same scenario and fold.",
        "Ensemble (N): per fold, the mean of the N seeds' v_pred, scored with the same VRMSE on test and on "
        "validation (each member's kept checkpoint); one value per fold, no spread; its drift score from the "
        "same members' drift draws, its Drift (% of distance) of one noise draw not computed (--).",
        nav.NOTE.format(how="mean over the folds of the mean over seeds")
        + " Worst drift ÷ LS: the held-out trajectory with the highest ratio.",
    ]
    notes.append(f"{DRIFT_COLUMN}: test/drift_pct (the horizontal dead-reckoning drift as % of the distance "
                 f"travelled), mean over the folds; '--' for runs logged before it existed. {DRIFT_HALF}: on how many "
                 f"trajectories the mean drift is at most {DRIFT_TARGET} × that of LS on the same trajectory (the "
                 "issue's drift target asks for all).")
    covered = folds.drop_duplicates("trajectory").sort_values("trajectory")
    if list(covered["trajectory"]) != TRAJECTORIES:
        notes.append(f"These runs cover the folds {', '.join(covered['split'])}: means and counts are "
                     "over these, not all 13 trajectories.")
    for variant, of_variant in table[table["kind"] == "mean"].groupby("variant", sort=False):
        chosen = of_variant[of_variant["picked"].astype(bool)]
        notes.append(chosen_line(variant, chosen.iloc[0]) if len(chosen) else
                     f"Scenario {variant}: no pick on validation (select={rule}): "
                     f"{nav.pick(of_variant.set_index('estimator'), rule)[1]}.")
    notes.append("Validation VRMSE: val/vrmse at the checkpoint each run kept (a model-based run's single value). "
                 "Val drift ÷ LS and Val drift m (LS m): the drift score on the validation trajectories "
                 "(val/nav/drift_ratio; val/nav/drift_final_m beside val/nav/ls_drift_final_m, full-beam LS on the "
                 "same draws), means over the folds. " + nav.rule_note(rule, "folds"))
    return notes


def chosen_line(variant: str, mean: pd.Series) -> str:
    """The notes' sentence on a scenario's validation pick (its mean row): validation scores, then test scores."""
    ratio = "" if variant == "III" or mean["model"] == "ls" else f" ({mean['ratio_ls']:.2f} × LS)"
    worse = [f"than {name} on {count(mean, flag, variant, model)}" for model, flag, name in
             [("kf", "worse_kf", "the Kalman filter"), ("ls", "worse_ls", "LS")]
             if mean["model"] != model and not (model == "ls" and variant == "III")]
    worse = f"worse {' and '.join(worse)} trajectories; " if worse else ""  # the filter under III: no reference
    drift = ("" if pd.isna(mean["nav_drift_ratio_mean"]) else
             f"; its test drift {mean['nav_drift_ratio_mean']:.2f} × LS (worst "
             f"T{int(mean['worst_drift_trajectory'])} {mean['worst_drift_ratio']:.2f})")
    return (f"Scenario {variant}, chosen on validation: {mean['estimator']} (mean validation VRMSE over the folds "
            f"{mean['val_vrmse_mean']:.3f}){nav.chosen_drift(mean)}; its LOTO test mean {mean['vrmse_mean']:.3f}"
            f"{ratio}; {worse}worst T{int(mean['worst_trajectory'])} ({mean['worst_vrmse']:.3f}){drift}.")


def loto_figure(table: pd.DataFrame) -> plt.Figure:
    """Test VRMSE per held-out trajectory and estimator (mean ± std over seeds), one panel per scenario."""
    folds = table[(table["kind"] == "fold")]
    variants = [v for v in SCENARIOS if v in set(folds["variant"])]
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
    """Each estimator's point of the Pareto figure (nav.point): test VRMSE ÷ LS (nav.XLABELS) and drift ÷ LS, its LOTO
    values, least to largest over its folds."""
    means = table[table["kind"] == "mean"]
    full_beam = {v: v == "III" or rows["ratio_ls"].isna().all() for v, rows in means.groupby("variant")}
    points = []
    for variant, estimator, rows, mean in estimators_of(table):
        if rows.empty:  # LS under III: no runs
            continue
        if full_beam[variant]:
            x = nav.spread(rows["nav_vrmse_mean"] / rows["nav_ls_vrmse_mean"],
                       mean["nav_vrmse_mean"] / mean["nav_ls_vrmse_mean"])
        else:
            x = nav.spread(rows["vrmse_mean"] / rows["ls_vrmse"], mean["ratio_ls"])
        y = nav.spread(rows["nav_drift_ratio_mean"], mean["nav_drift_ratio_mean"])
        points.append(nav.point(variant, estimator, bool(mean["ensemble"]), x, y, nav.XLABELS[full_beam[variant]]))
    return pd.DataFrame(points, columns=["variant", "estimator", "ensemble", "xlabel", "x", "x_lo", "x_hi", "y",
                                         "y_lo", "y_hi"])


def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
    """The per-trajectory test table, the validation table, the notes with the picks, and the figures."""
    rule = nav.select_rule(cfg)
    numbers, problems = loto_table(runs, cfg)
    cells, validation = loto_display(numbers)
    points = loto_points(numbers)
    figures = {"fig_loto.png": loto_figure(numbers),
               "fig_loto_pareto.png": nav.pareto_figure(points, "Leave-one-trajectory-out: test VRMSE against drift, "
                                                            "both ÷ LS (LOTO means; lower left is better)")}
    notes = [*loto_notes(numbers, rule), *nav.front_notes(points)]
    if figures["fig_loto_pareto.png"] is not None:
        notes.append(nav.FIGURE_NOTE.format(figure="fig_loto_pareto.png", centre="LOTO mean", over="folds"))
    return Tables(numbers, cells, [*notes, *problems], figures,
                  [("Validation VRMSE per fold (the pick uses these only)", validation)])


LOTO = Study("loto", "Leave-one-trajectory-out: test VRMSE of every held-out trajectory", build, order=110)
