"""The beyond study's numbers (table.csv): per scenario, estimator and split the test and validation VRMSE over seeds
and of seed ensembles, the ratio to LS, the drift score, the test trajectories worse than the Kalman filter, the
targets and the validation pick."""

from __future__ import annotations

import re
from collections.abc import Iterator

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from .. import nav
from ..aggregate import DRIFT, LS_UNDEFINED, aggregate
from ..ensemble import ensemble_rows
from ..runs import VAL_BEST, with_trajectories
from ..scenarios import in_scenario_order, looked_up, scenario_label
from ..sentences import sentence
from ..specs import display, estimator_keys, trained

SPLITS = ["S1", "S2", "S3"]
# Per scenario what the test VRMSE must reach: a ratio to the LS of the same variant and split, or m/s where LS is
# undefined (variant III).
TARGETS = {"I": ("ratio", 0.55), "II": ("ratio", 0.60), "III": ("vrmse", 0.085)}
NO_TARGET = (None, np.nan)
# The estimators that need LS, which variant III cannot run: each gets a row there that says why.
NEEDS_LS = {"ls": LS_UNDEFINED, "deeponet-ls": sentence("beyond.ls_residual", ls_undefined=LS_UNDEFINED)}
# One estimator's means over the splits: what the validation pick reads, and the drift score's test columns.
SPLIT_MEANS = ["val_vrmse_mean", *(f"{column}_mean" for column in nav.COLUMNS)]


def beyond_table(runs: pd.DataFrame, cfg: DictConfig) -> tuple[pd.DataFrame, list[str]]:
    """Per scenario, estimator and split: test and validation VRMSE over seeds, seed ensembles, the ratio to the LS
    of the same variant and split, the trajectories worse than the Kalman filter, the targets and the pick.

    Args:
        runs: the study's FINISHED runs (report.runs.find_runs).
        cfg: the report's config (tracking_uri for the artifacts, select for the pick).

    Returns:
        The rows (one per scenario, estimator and split; the seed ensembles' after their estimator's) and the notes
        on what an ensemble left out.
    """
    runs = nav.with_nav(with_trajectories(runs, cfg).assign(val_vrmse=runs[VAL_BEST]))
    table = _seed_rows(runs)
    keys = estimator_keys(runs)
    ensembles, notes = ensemble_rows(runs[trained(runs)], lambda row: scenario_label(row, table, keys), cfg)
    table = pd.concat([table, ensembles, pd.DataFrame(_undefined_rows(table))], ignore_index=True)
    table["note"] = table["note"].fillna("") if "note" in table else ""
    table["ratio_ls"] = _ratio_to_ls(table)
    table[["worse_kf", "compared_kf"]] = _worse_than_kf(table)
    table = in_scenario_order(_with_targets(table), runs, e=table["estimator"], k=table["kind"] == "ensemble",
                              s=table["split"])
    return _with_picks(table, nav.select_rule(cfg)), notes


def _seed_rows(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per scenario, estimator and split over its seeds, named within its scenario."""
    table = aggregate(runs, ["vrmse", "val_vrmse", DRIFT, *nav.COLUMNS, *_trajectory_metrics(runs)])
    keys = estimator_keys(runs)
    table["estimator"] = [scenario_label(row, table, keys) for _, row in table.iterrows()]
    table["kind"] = "seeds"
    return table


def _undefined_rows(table: pd.DataFrame) -> list[dict]:
    """Under variant III, per split, a row for each estimator of NEEDS_LS that did not run there, saying why."""
    splits = sorted(set(table.loc[table["variant"] == "III", "split"]))
    ran = set(zip(table["model"], table["variant"], table["split"], strict=True))
    return [{"model": model, "variant": "III", "split": split, "estimator": display(table, model), "kind": "seeds",
             "n": 0, "note": f"undefined: {why}"}
            for split in splits for model, why in NEEDS_LS.items()
            if (model == "ls" or (table["model"] == model).any()) and (model, "III", split) not in ran]


def _ratio_to_ls(table: pd.DataFrame) -> np.ndarray:
    """Each row's mean test VRMSE ÷ that of LS of the same variant and split; NaN under III and without LS."""
    ls = table[(table["model"] == "ls") & (table["kind"] == "seeds")].dropna(subset=["vrmse_mean"])
    reference = looked_up(ls.set_index(["variant", "split"])["vrmse_mean"], table, ["variant", "split"])
    return np.where(table["variant"] == "III", np.nan, table["vrmse_mean"] / reference)


def _with_targets(table: pd.DataFrame) -> pd.DataFrame:
    """The table with each row's target (as ASCII text) and whether the row meets it (NA where not scored)."""
    kind = table["variant"].map(lambda v: TARGETS.get(v, NO_TARGET)[0])
    threshold = table["variant"].map(lambda v: TARGETS.get(v, NO_TARGET)[1])
    value = table["ratio_ls"].where(kind == "ratio", table["vrmse_mean"])
    table["target"] = [target_text(v, ascii=True) for v in table["variant"]]
    table["target_met"] = pd.Series(value <= threshold, dtype="boolean").mask(value.isna() | threshold.isna())
    return table


def _with_picks(table: pd.DataFrame, rule: str) -> pd.DataFrame:
    """The table with `picked`: the rows of each scenario's validation pick under select=`rule` (nav.pick)."""
    splits = beyond_splits(table)
    table["picked"] = False
    for variant in dict.fromkeys(table["variant"]):
        chosen, _ = nav.pick(scenario_scores(table, variant, splits), rule)  # validation columns only
        table.loc[(table["variant"] == variant) & (table["estimator"] == chosen), "picked"] = True
    return table


def _trajectory_metrics(runs: pd.DataFrame) -> list[str]:
    """The per-test-trajectory VRMSE metrics the runs logged (test/T<i>/vrmse, unprefixed: 'T<i>/vrmse')."""
    return sorted(c.removeprefix("metrics.test/") for c in runs if re.fullmatch(r"metrics\.test/T\d+/vrmse", c))


def _worse_than_kf(table: pd.DataFrame) -> pd.DataFrame:
    """Per row, the test trajectories where its mean VRMSE exceeds the Kalman filter's of the same variant and
    split ('T9', '' for none) and how many were compared; NaN for the filter itself and for rows without
    per-trajectory scores."""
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
    """The target of a scenario as text.

    Args:
        variant: the scenario.
        ascii: without ≤ and ×, for table.csv.

    Returns:
        e.g. '≤ 0.55 × LS' (ascii: '<= 0.55 x LS') or '≤ 0.085 m/s'; '' for a scenario without a target.
    """
    if variant not in TARGETS:
        return ""
    kind, value = TARGETS[variant]
    text = f"≤ {value:.2f} × LS" if kind == "ratio" else f"≤ {value:.3f} m/s"
    return text.replace("≤", "<=").replace("×", "x") if ascii else text


def beyond_splits(table: pd.DataFrame) -> list[str]:
    """The splits of the table.

    Args:
        table: the rows of beyond_table.

    Returns:
        S1-S3 first, any other after, each once.
    """
    present = set(table["split"])
    return [s for s in SPLITS if s in present] + sorted(present - set(SPLITS))


def beyond_rows(table: pd.DataFrame) -> Iterator[tuple[str, str, pd.DataFrame, bool]]:
    """The table's estimators, one scenario at a time.

    Args:
        table: the rows of beyond_table.

    Returns:
        (variant, estimator, its rows indexed by split, whether it is undefined there) in the table's order.
    """
    for (variant, estimator), rows in table.groupby(["variant", "estimator"], sort=False):
        yield variant, estimator, rows.set_index("split"), rows["note"].str.startswith("undefined").all()


def split_means(rows: pd.DataFrame, splits: list[str]) -> dict[str, float]:
    """One estimator's means over the splits.

    Args:
        rows: its rows, indexed by split.
        splits: the table's splits (beyond_splits).

    Returns:
        The validation VRMSE and the nav columns (SPLIT_MEANS), each NaN unless every split has it.
    """
    return {"val_vrmse_mean": validation_score(rows, splits), **nav.over_rows(rows.reindex(splits), True)}


def scenario_scores(table: pd.DataFrame, variant: str, splits: list[str]) -> pd.DataFrame:
    """What the validation pick of one scenario reads.

    Args:
        table: the rows of beyond_table.
        variant: the scenario.
        splits: the table's splits (beyond_splits).

    Returns:
        One row per estimator of the scenario that has runs, by name: its split_means.
    """
    scores = {estimator: split_means(rows, splits) for v, estimator, rows, undefined in beyond_rows(table)
              if v == variant and not undefined}
    return pd.DataFrame(list(scores.values()), index=list(scores), columns=SPLIT_MEANS, dtype=float)


def validation_score(rows: pd.DataFrame, splits: list[str]) -> float:
    """One estimator's validation score.

    Args:
        rows: its rows, indexed by split.
        splits: the table's splits (beyond_splits).

    Returns:
        The mean over the splits of its mean validation VRMSE; NaN unless every split has one.
    """
    if "val_vrmse_mean" not in rows or not set(splits) <= set(rows.index):
        return np.nan
    values = rows.loc[splits, "val_vrmse_mean"]
    return np.nan if values.isna().any() else float(values.mean())
