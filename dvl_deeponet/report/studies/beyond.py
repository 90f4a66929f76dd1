"""Beyond the paper: every estimator per scenario and split against least squares, seed ensembles, the targets, the
drift against LS and the validation pick."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ...scoring.plots import plt
from .. import nav
from ..aggregate import DRIFT, DRIFT_NOTE, LS_UNDEFINED, aggregate, label, mean_std, number
from ..departures import PAPER, cell, departures
from ..ensemble import ensemble_rows
from ..escape import figure
from ..runs import validation_minimum, with_trajectories
from ..specs import UNRANKED, display, estimator_keys, rank_of, ranks, trained
from ..study import Study, Tables
from ..tracks import tracks_figure

SCENARIOS = ["I", "II", "III"]
SPLITS = ["S1", "S2", "S3"]
# The targets per scenario: the test VRMSE against the LS of the same variant and split, or in m/s
# where LS is undefined (variant III).
TARGETS = {"I": ("ratio", 0.55), "II": ("ratio", 0.60), "III": ("vrmse", 0.085)}
NEEDS_LS = {"ls": LS_UNDEFINED, "deeponet-ls": f"a residual on LS, which is undefined here: {LS_UNDEFINED}"}
# One estimator's means over the splits: what the validation pick reads, and the drift score's test columns.
SPLIT_MEANS = ["val_vrmse_mean", *(f"{column}_mean" for column in nav.COLUMNS)]


def beyond_label(row: pd.Series, table: pd.DataFrame, keys: list[str]) -> str:
    """label() told apart within the row's scenario only: the variant is a column of its own here (keys: the runs'
    estimator keys)."""
    told_apart = [k for k in keys if k not in ("model", "variant", "split") and k in table]
    return label(row, table[table["variant"] == row["variant"]], told_apart)


def beyond_table(runs: pd.DataFrame, cfg: DictConfig) -> tuple[pd.DataFrame, list[str]]:
    """Per scenario, estimator and split: test and validation VRMSE over seeds, seed ensembles, the ratio to the LS
    of the same variant and split, and whether the issue's target is met. Returns the rows and notes."""
    runs = nav.with_nav(with_trajectories(runs, cfg).assign(val_vrmse=validation_minimum(runs, cfg)))
    table = aggregate(runs, ["vrmse", "val_vrmse", DRIFT, *nav.COLUMNS, *trajectory_metrics(runs)])
    keys = estimator_keys(runs)
    table["estimator"] = [beyond_label(row, table, keys) for _, row in table.iterrows()]
    table["kind"] = "seeds"
    ensembles, notes = ensemble_rows(runs[trained(runs)], lambda row: beyond_label(row, table, keys), cfg)
    undefined = [{"model": model, "variant": "III", "split": split, "estimator": display(table, model), "kind": "seeds",
                  "n": 0, "note": f"undefined: {why}"}
                 for split in sorted(set(table.loc[table["variant"] == "III", "split"]))
                 for model, why in NEEDS_LS.items()
                 if (model == "ls" or (table["model"] == model).any())
                 and not ((table["model"] == model) & (table["variant"] == "III") & (table["split"] == split)).any()]
    table = pd.concat([table, ensembles, pd.DataFrame(undefined)], ignore_index=True)
    table["note"] = table["note"].fillna("") if "note" in table else ""
    ls = table[(table["model"] == "ls") & (table["kind"] == "seeds")].dropna(subset=["vrmse_mean"])
    ls = ls.set_index(["variant", "split"])["vrmse_mean"]
    reference = pd.Series([ls.get((v, s), np.nan) for v, s in zip(table["variant"], table["split"], strict=True)])
    table["ratio_ls"] = np.where(table["variant"] == "III", np.nan, table["vrmse_mean"] / reference)
    kind = table["variant"].map(lambda v: TARGETS.get(v, (None, np.nan))[0])
    threshold = table["variant"].map(lambda v: TARGETS.get(v, (None, np.nan))[1])
    value = table["ratio_ls"].where(kind == "ratio", table["vrmse_mean"])
    table[["worse_kf", "compared_kf"]] = worse_than_kf(table)
    table["target"] = [target_text(v, ascii=True) for v in table["variant"]]
    table["target_met"] = pd.Series(value <= threshold, dtype="boolean").mask(value.isna() | threshold.isna())
    order = pd.DataFrame({"v": table["variant"].map(lambda v: SCENARIOS.index(v) if v in SCENARIOS else 9),
                          "m": rank_of(table["model"], ranks(runs, "beyond")),  # model.order.beyond
                          "k": table["kind"] == "ensemble", "e": table["estimator"], "s": table["split"]})
    table = table.loc[order.sort_values(["v", "m", "e", "k", "s"], kind="stable").index].reset_index(drop=True)
    return with_picks(table, nav.select_rule(cfg)), notes


def with_picks(table: pd.DataFrame, rule: str) -> pd.DataFrame:
    """The table with `picked`: the rows of each scenario's validation pick under select=`rule` (nav.pick)."""
    splits = beyond_splits(table)
    table["picked"] = False
    for variant in dict.fromkeys(table["variant"]):
        chosen, _ = nav.pick(scenario_scores(table, variant, splits), rule)  # validation columns only
        table.loc[(table["variant"] == variant) & (table["estimator"] == chosen), "picked"] = True
    return table


def split_means(rows: pd.DataFrame, splits: list[str]) -> dict[str, float]:
    """One estimator's means over the splits (rows indexed by split): validation VRMSE and the nav columns, NaN
    unless every split has them."""
    return {"val_vrmse_mean": validation_score(rows, splits), **nav.over_rows(rows.reindex(splits), True)}


def scenario_scores(table: pd.DataFrame, variant: str, splits: list[str]) -> pd.DataFrame:
    """Each estimator of one scenario that has runs, by name: its split_means."""
    scores = {estimator: split_means(rows, splits) for v, estimator, rows, undefined in beyond_rows(table)
              if v == variant and not undefined}
    return pd.DataFrame(list(scores.values()), index=list(scores), columns=SPLIT_MEANS, dtype=float)


def trajectory_metrics(runs: pd.DataFrame) -> list[str]:
    """The per-test-trajectory VRMSE metrics the runs logged (test/T<i>/vrmse, unprefixed: 'T<i>/vrmse')."""
    return sorted(c.removeprefix("metrics.test/") for c in runs if re.fullmatch(r"metrics\.test/T\d+/vrmse", c))


def worse_than_kf(table: pd.DataFrame) -> pd.DataFrame:
    """Per row, the test trajectories where its mean VRMSE exceeds the Kalman filter's of the same variant and
    split ('T9', '' for none) and how many were compared; NaN for the filter itself and rows without
    per-trajectory scores (runs logged before them)."""
    columns = [c for c in table if re.fullmatch(r"T\d+/vrmse_mean", c)]
    kf = table[(table["model"] == "kf") & (table["kind"] == "seeds")].set_index(["variant", "split"])
    kf = kf[~kf.index.duplicated()]  # one filter per scenario and split (it reads no tagged input)
    cells = []
    for _, row in table.iterrows():
        key = (row["variant"], row["split"])
        ref = kf.loc[key, columns].dropna() if row["model"] != "kf" and key in kf.index else pd.Series()
        mine = row[ref.index]
        if ref.empty or mine.isna().any():
            cells.append((np.nan, np.nan))
            continue
        worse = [c.removesuffix("/vrmse_mean") for c in ref.index if mine[c] > ref[c]]
        cells.append((" ".join(worse), len(ref)))
    return pd.DataFrame(cells, columns=["worse_kf", "compared_kf"], index=table.index)


def target_text(variant: str, ascii: bool = False) -> str:
    """The issue's target of a scenario, e.g. '≤ 0.55 × LS' (ascii: '<= 0.55 x LS'), '' where it sets none."""
    if variant not in TARGETS:
        return ""
    kind, value = TARGETS[variant]
    text = f"≤ {value:.2f} × LS" if kind == "ratio" else f"≤ {value:.3f} m/s"
    return text.replace("≤", "<=").replace("×", "x") if ascii else text


def beyond_splits(table: pd.DataFrame) -> list[str]:
    """The splits of the table: S1-S3 first, any other after."""
    present = set(table["split"])
    return [s for s in SPLITS if s in present] + sorted(present - set(SPLITS))


def beyond_rows(table: pd.DataFrame):
    """(variant, estimator, its rows indexed by split, undefined) in the table's order."""
    for (variant, estimator), rows in table.groupby(["variant", "estimator"], sort=False):
        yield variant, estimator, rows.set_index("split"), rows["note"].str.startswith("undefined").all()


def beyond_display(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The test table (VRMSE and ratio to LS per split, target) and the validation table, as text cells."""
    splits = beyond_splits(table)
    test, validation = [], []
    for variant, estimator, rows, undefined in beyond_rows(table):
        cells = {"Scenario": variant, "Estimator": estimator}
        for split in splits:
            row = rows.loc[split] if split in rows.index else None
            if undefined or row is None:
                cells |= dict.fromkeys([f"{split} {c}" for c in ("test VRMSE", "÷ LS", "drift %", "drift ÷ LS")],
                                       "undefined" if undefined else "--")
                continue
            if row["kind"] == "ensemble":
                cells[f"{split} test VRMSE"] = ensemble_cell(row, "vrmse")
            else:
                cells[f"{split} test VRMSE"] = f"{mean_std(row, 'vrmse')} ({int(row['n'])})"
            cells[f"{split} ÷ LS"] = ("undefined (no LS)" if variant == "III" else
                                      "1 (reference)" if row["model"] == "ls" else number(row["ratio_ls"], 2))
            cells[f"{split} drift %"] = "--" if row["kind"] == "ensemble" else mean_std(row, DRIFT)
            cells[f"{split} drift ÷ LS"] = drift_cell(row)
        cells |= nav_cells(rows, splits, undefined)
        cells["Worse than KF"] = "undefined" if undefined else worse_cell(rows, splits)
        cells[f"Target {target_text(variant) or '--'}"] = verdict(rows, splits, undefined)
        cells["Setup"] = setup_over_splits(rows)
        test.append(cells)
        cells = {"Scenario": variant, "Estimator": estimator}
        for split in splits:
            row = rows.loc[split] if split in rows.index else None
            cells[f"{split} val VRMSE"] = (
                "undefined" if undefined else "--" if row is None or pd.isna(row["val_vrmse_mean"]) else
                ensemble_cell(row, "val_vrmse") if row["kind"] == "ensemble" else
                f"{mean_std(row, 'val_vrmse')} ({int(row['n'])})")
        cells["Mean over splits"] = number(validation_score(rows, splits), 3)
        validation.append(cells | validation_drift_cells(rows, splits, undefined))
    # The target column's name differs per scenario: one column, its cells say the target.
    test = pd.DataFrame(test)
    target_columns = [c for c in test if c.startswith("Target ")]
    test["Target met on every split"] = [
        next((row[c] if row[c] in ("undefined", "--") else f"{row[c]} ({c.removeprefix('Target ')})"
              for c in target_columns if pd.notna(row[c])), "--")
        for _, row in test.iterrows()]
    test["Setup"] = test.pop("Setup")  # last, as in every table
    return test.drop(columns=target_columns), pd.DataFrame(validation)


def drift_cell(row: pd.Series) -> str:
    """One split's test drift ÷ LS: mean ± std over seeds, an ensemble's one value, '--' for runs without it."""
    if pd.isna(row.get("nav_drift_ratio_mean")):
        return "--"
    if row["kind"] == "ensemble" or row.get("n") == 1:
        return f"{row['nav_drift_ratio_mean']:.2f}"
    return f"{row['nav_drift_ratio_mean']:.2f} ± {row['nav_drift_ratio_std']:.2f}"


def nav_cells(rows: pd.DataFrame, splits: list[str], undefined: bool) -> dict[str, str]:
    """The worst test trajectory's drift ÷ LS over the splits (and its split), the mean final drift over the splits."""
    if undefined:
        return dict.fromkeys(["Worst drift ÷ LS", "Final drift (m)"], "undefined")
    worst = rows.reindex(splits)["nav_drift_ratio_worst_mean"].astype(float)
    means = split_means(rows, splits)
    return {"Worst drift ÷ LS": "--" if worst.isna().any() else f"{worst.max():.2f} ({worst.idxmax()})",
            "Final drift (m)": number(means["nav_drift_final_m_mean"], 1)}


def validation_drift_cells(rows: pd.DataFrame, splits: list[str], undefined: bool) -> dict[str, str]:
    """The validation table's drift cells (nav.validation_cells) of the means over the splits."""
    if undefined:
        return dict.fromkeys(nav.VALIDATION_CELLS, "undefined")
    return nav.validation_cells(split_means(rows, splits))


def setup_over_splits(rows: pd.DataFrame) -> str:
    """One estimator's Setup over its splits: every departure of any split, 'paper' if none, '--' without runs."""
    cells = rows["setup"].dropna() if "setup" in rows else pd.Series(dtype=object)
    cells = cells[cells != ""]
    return ("; ".join(departures(cells)) or PAPER) if len(cells) else cell(None)


def worse_cell(rows: pd.DataFrame, splits: list[str]) -> str:
    """'1 of 6 (T9)': test trajectories of all splits where the estimator is worse than the Kalman filter; '--'
    for the filter itself or a split without per-trajectory scores."""
    scored = [rows.loc[s] for s in splits if s in rows.index]
    if len(scored) < len(splits) or any(pd.isna(r.get("compared_kf")) for r in scored):
        return "--"
    worse = [t for r in scored for t in r["worse_kf"].split()]
    compared = sum(int(r["compared_kf"]) for r in scored)
    return f"{len(worse)} of {compared}" + (f" ({', '.join(worse)})" if worse else "")


def ensemble_cell(row: pd.Series, key: str) -> str:
    """An ensemble's VRMSE: one value, no spread."""
    return f"{row[f'{key}_mean']:.3f} (ensemble of {int(row['n'])})"


def verdict(rows: pd.DataFrame, splits: list[str], undefined: bool) -> str:
    """'yes', 'no: S2, S3' (the splits that miss it) or 'undefined' for one estimator of one scenario."""
    if undefined:
        return "undefined"
    met = {s: rows.loc[s, "target_met"] for s in splits if s in rows.index}
    met = {s: None if pd.isna(m) else bool(m) for s, m in met.items()}
    if not any(m is not None for m in met.values()):
        return "--"
    missing = [s for s in splits if met.get(s) is None]
    failed = [s for s in splits if met.get(s) is False]
    if not missing and not failed:
        return "yes"
    return "no: " + ", ".join([*failed, *(f"{s} not scored" for s in missing)])


def validation_score(rows: pd.DataFrame, splits: list[str]) -> float:
    """Mean over the splits of the mean validation VRMSE; nan unless every split has one."""
    if "val_vrmse_mean" not in rows or not set(splits) <= set(rows.index):
        return np.nan
    values = rows.loc[splits, "val_vrmse_mean"]
    return np.nan if values.isna().any() else float(values.mean())


def beyond_notes(table: pd.DataFrame, rule: str = "vrmse") -> list[str]:
    """Definitions, then per scenario who meets the issue's target and which estimator validation picks
    (select=`rule`)."""
    splits = beyond_splits(table)
    notes = [
        "Test VRMSE (m/s): mean ± std over seeds (n runs; std 0 when n = 1: LS and the Kalman filter are "
        "model-based and run once, seed 0). ÷ LS = mean test VRMSE / test VRMSE of least squares of the same "
        "variant and split. Under variant III least squares is undefined (" + LS_UNDEFINED + "), so there is "
        "no ratio and the absolute VRMSE is what counts.",
        "Ensemble (N): for every learned estimator with >= 2 seeds, the mean of the N members' v_pred per "
        "(trajectory, t) on identical rows (same trajectory, t, v_true in every member), scored with the "
        "same VRMSE (sqrt of the mean squared vector-error norm), on test and on validation (each member's "
        "kept checkpoint). One value per split: no std.",
        DRIFT_NOTE + " Drift % per split: of that split's test trajectories, one noise draw; not computed for "
        "ensembles (--).",
        nav.NOTE.format(how="per split the mean over its test trajectories, mean ± std over seeds")
        + " Worst drift ÷ LS: the highest ratio of one test trajectory (test/nav/drift_ratio_worst, mean over "
        "seeds) over the splits, and its split; Final drift (m): mean over the splits.",
        "Worse than KF: on how many of the test trajectories of all splits (two per split) the estimator's mean "
        "test VRMSE over seeds (test/T<i>/vrmse; an ensemble's from its mean v_pred on that trajectory) exceeds "
        "the Kalman filter's, and which; '--' for the filter itself.",
        "Validation VRMSE (m/s): val/vrmse at the checkpoint each learned run kept (the minimum over its "
        "epochs), the single value of a model-based run (the Kalman filter tunes its process noise on "
        "these same validation trajectories) and an ensemble's from its members' validation predictions. "
        "Val drift ÷ LS and Val drift m (LS m): the drift score on the validation trajectories (val/nav/drift_ratio; "
        "val/nav/drift_final_m beside val/nav/ls_drift_final_m, full-beam LS on the same draws), means over the "
        "splits. Model selection uses only these numbers. " + nav.rule_note(rule, "splits"),
    ]
    if splits != SPLITS:
        notes.append(f"These runs cover {', '.join(splits)}: 'every split' means these, not S1, S2, S3.")
    for variant in [v for v in SCENARIOS if v in set(table["variant"])]:
        scored = [(estimator, rows) for v, estimator, rows, undefined in beyond_rows(table)
                  if v == variant and not undefined]
        meeting = [e for e, rows in scored if verdict(rows, splits, False) == "yes"]
        line = (f"Scenario {variant}, target {target_text(variant)} on every split: "
                + (f"met by {', '.join(meeting)}." if meeting else "met by no estimator."))
        picked = [(e, rows) for e, rows in scored if rows["picked"].astype(bool).any()]
        if picked:
            line += " " + chosen_line(*picked[0], variant, splits)
        else:
            line += (f" No pick on validation (select={rule}): "
                     f"{nav.pick(scenario_scores(table, variant, splits), rule)[1]}.")
        notes.append(line)
    notes.append("Reading the rows that meet a target off the test columns checks the issue's targets; it is "
                 "not model selection: picking the best row after seeing the test numbers fits the test set. "
                 "The estimator 'chosen on validation' is the honest pick, made from validation numbers alone.")
    return notes


def chosen_line(best: str, rows: pd.DataFrame, variant: str, splits: list[str]) -> str:
    """The notes' sentence on a scenario's validation pick: its validation scores, then its test scores."""
    means = split_means(rows, splits)
    tests = "; ".join(
        f"{s} {rows.loc[s, 'vrmse_mean']:.3f}"
        + ("" if variant == "III" or pd.isna(rows.loc[s, "ratio_ls"]) else
           f" ({rows.loc[s, 'ratio_ls']:.2f} × LS)") for s in splits)
    drift = ("" if pd.isna(means["nav_drift_ratio_mean"]) else
             "; its test drift ÷ LS: " + "; ".join(f"{s} {rows.loc[s, 'nav_drift_ratio_mean']:.2f}" for s in splits))
    return (f"Chosen on validation: {best} (mean validation VRMSE over the splits {means['val_vrmse_mean']:.3f})"
            f"{nav.chosen_drift(means)}; its test VRMSE: {tests}; test trajectories where it is worse than KF: "
            f"{worse_cell(rows, splits)}; target met on every split: {verdict(rows, splits, False)}{drift}.")


def beyond_points(table: pd.DataFrame) -> pd.DataFrame:
    """Each estimator's point of the Pareto figure (nav.point): test VRMSE ÷ LS (nav.XLABELS) and drift ÷ LS, means
    over the splits, least to largest over them."""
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
    return pd.DataFrame(points, columns=["variant", "estimator", "ensemble", "xlabel", "x", "x_lo", "x_hi", "y",
                                         "y_lo", "y_hi"])


def beyond_figure(table: pd.DataFrame, ranked: dict[str, float]) -> plt.Figure:
    """Test VRMSE per split and estimator (ensembles hollow), one panel per scenario, LS and the issue's target;
    ranked: the models' ranks in these tables, C<rank> their colours (unranked ones: the next free)."""
    splits = beyond_splits(table)
    variants = [v for v in SCENARIOS if v in set(table["variant"])]
    x = np.arange(len(splits))
    fig, axes = plt.subplots(1, len(variants), figsize=(5.4 * len(variants), 5.2), layout="constrained",
                             squeeze=False)
    models = dict.fromkeys(table["model"].dropna())
    colours = {m: f"C{int(ranked[m])}" for m in models if ranked.get(m, UNRANKED) < UNRANKED}
    free = max((int(r) + 1 for r in ranked.values() if r < UNRANKED), default=0)
    colours |= {m: f"C{i}" for i, m in enumerate((m for m in models if m not in colours), free)}
    for ax, variant in zip(axes[0], variants, strict=True):
        shown = [(e, rows) for v, e, rows, undefined in beyond_rows(table)
                 if v == variant and not undefined and not (rows["model"] == "ls").all()]
        width = 0.8 / max(len(shown), 1)
        for i, (estimator, rows) in enumerate(shown):
            rows = rows.reindex(splits)
            ensemble = (rows["kind"] == "ensemble").any()
            model = rows["model"].dropna().iloc[0]
            ax.errorbar(x - 0.4 + width * (i + 0.5), rows["vrmse_mean"],
                        yerr=None if ensemble else rows["vrmse_std"], fmt="D" if ensemble else "o",
                        mfc="none" if ensemble else colours[model], color=colours[model], capsize=3, ms=6,
                        label=figure(estimator))
        ls = table[(table["variant"] == variant) & (table["model"] == "ls") & (table["kind"] == "seeds")]
        ls = ls.dropna(subset=["vrmse_mean"]).set_index("split")["vrmse_mean"].reindex(splits)
        kind, threshold = TARGETS.get(variant, (None, np.nan))
        if ls.notna().any():
            ax.hlines(ls, x - 0.45, x + 0.45, colors="k", linestyles="--",
                      label=figure(f"{display(table, 'ls')} (reference)"))
        if kind == "ratio" and ls.notna().any():
            ax.hlines(ls * threshold, x - 0.45, x + 0.45, colors="C3", linestyles=":",
                      label=f"target {target_text(variant)}")
        elif kind == "vrmse":
            ax.axhline(threshold, color="C3", ls=":", label=f"target {target_text(variant)}")
        if variant == "III" or ls.isna().all():
            ax.text(0.02, 0.98, "LS undefined (rank(H_p) < 3 at outages)" if variant == "III" else "no LS runs",
                    transform=ax.transAxes, va="top", fontsize="small")
        ax.set(xticks=x, xticklabels=[figure(s) for s in splits], xlabel="split", ylabel="test VRMSE [m/s]",
               title=f"Scenario {variant}")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.suptitle("Beyond the paper: test VRMSE per split (mean ± std over seeds; hollow: seed ensemble)")
    return fig


def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
    """The test and validation tables, the notes on targets and the validation pick, the figures."""
    rule = nav.select_rule(cfg)
    numbers, problems = beyond_table(runs, cfg)
    cells, validation = beyond_display(numbers)
    points = beyond_points(numbers)
    figures = {"fig_beyond.png": beyond_figure(numbers, ranks(runs, "beyond")),
               "fig_beyond_pareto.png": nav.pareto_figure(points, "Beyond the paper: test VRMSE against drift, both ÷ "
                                                                  "LS (means over the splits; lower left is better)")}
    for variant in [v for v in SCENARIOS if v in set(runs["tags.variant"])]:
        figures[f"fig_tracks_{variant}.png"] = tracks_figure(runs[runs["tags.variant"] == variant], cfg,
                                                             f"Scenario {variant}: dead-reckoned test tracks")
    notes = [*beyond_notes(numbers, rule), *nav.front_notes(points)]
    if figures["fig_beyond_pareto.png"] is not None:
        notes.append(nav.FIGURE_NOTE.format(figure="fig_beyond_pareto.png", centre="mean over the splits",
                                            over="splits"))
    return Tables(numbers, cells, [*notes, *problems], figures,
                  [("Validation VRMSE per split (model selection uses these only)", validation)])


BEYOND = Study("beyond", "Beyond the paper: test VRMSE of every estimator per scenario and split, against least "
               "squares", build, order=100)
