"""The beyond study's text cells (table.md, table.tex): the test table (VRMSE, ÷ LS and drift per split, the worst
drift, the trajectories worse than the Kalman filter, the target) and the validation table."""

from __future__ import annotations

import pandas as pd

from .. import nav
from ..aggregate import DRIFT, mean_std, number
from ..scenarios import ratio_cell, setup_over_splits
from .beyond_numbers import beyond_rows, beyond_splits, split_means, target_text, validation_score

SPLIT_CELLS = ["test VRMSE", "÷ LS", "drift %", "drift ÷ LS"]  # the test table's columns of each split
NAV_CELLS = ["Worst drift ÷ LS", "Final drift (m)"]
TARGET = "Target "  # the start of the per-scenario target columns, which become one column
NOT_SCORED = ("undefined", "--")


def beyond_display(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The study's two tables as text cells.

    Args:
        table: the rows of beyond_numbers.beyond_table.

    Returns:
        The test table (VRMSE and ratio to LS per split, drift, the trajectories worse than KF, the target met) and
        the validation table (validation VRMSE per split, its mean, the validation drift), one row per estimator of
        each scenario.
    """
    splits = beyond_splits(table)
    test, validation = [], []
    for variant, estimator, rows, undefined in beyond_rows(table):
        name = {"Scenario": variant, "Estimator": estimator}
        test.append(name | _test_cells(variant, rows, splits, undefined))
        validation.append(name | _validation_cells(rows, splits, undefined))
    return _one_target_column(pd.DataFrame(test)), pd.DataFrame(validation)


def _test_cells(variant: str, rows: pd.DataFrame, splits: list[str], undefined: bool) -> dict[str, str]:
    """One estimator's row of the test table after its name (the target under a column of its scenario's own)."""
    cells = {}
    for split in splits:
        cells |= _split_cells(variant, split, rows.loc[split] if split in rows.index else None, undefined)
    cells |= _nav_cells(rows, splits, undefined)
    cells |= (dict.fromkeys(nav.UNCERTAINTY_CELLS, "undefined") if undefined
              else nav.uncertainty_cells(split_means(rows, splits)))
    cells["Worse than KF"] = "undefined" if undefined else worse_cell(rows, splits)
    cells[f"{TARGET}{target_text(variant) or '--'}"] = verdict(rows, splits, undefined)
    cells["Setup"] = setup_over_splits(rows)
    return cells


def _split_cells(variant: str, split: str, row: pd.Series | None, undefined: bool) -> dict[str, str]:
    """The test cells of one split: VRMSE (n), ÷ LS, drift %, drift ÷ LS; row None: the split has no runs."""
    if undefined or row is None:
        return dict.fromkeys([f"{split} {c}" for c in SPLIT_CELLS], "undefined" if undefined else "--")
    values = [_vrmse_cell(row, "vrmse"), ratio_cell(row, variant),
              "--" if row["kind"] == "ensemble" else mean_std(row, DRIFT), _drift_cell(row)]
    return {f"{split} {c}": value for c, value in zip(SPLIT_CELLS, values, strict=True)}


def _validation_cells(rows: pd.DataFrame, splits: list[str], undefined: bool) -> dict[str, str]:
    """One estimator's row of the validation table after its name: VRMSE per split, their mean, the drift cells."""
    cells = {f"{split} val VRMSE": _validation_cell(rows.loc[split] if split in rows.index else None, undefined)
             for split in splits}
    cells["Mean over splits"] = number(validation_score(rows, splits), 3)
    drift = (dict.fromkeys(nav.VALIDATION_CELLS, "undefined") if undefined else
             nav.validation_cells(split_means(rows, splits)))
    return cells | drift


def _validation_cell(row: pd.Series | None, undefined: bool) -> str:
    """One split's validation VRMSE; '--' for a split without runs or without the score."""
    if undefined:
        return "undefined"
    if row is None or pd.isna(row["val_vrmse_mean"]):
        return "--"
    return _vrmse_cell(row, "val_vrmse")


def _vrmse_cell(row: pd.Series, key: str) -> str:
    """A VRMSE: mean ± std over seeds and their number, or an ensemble's one value and its size."""
    if row["kind"] == "ensemble":
        return f"{row[f'{key}_mean']:.3f} (ensemble of {int(row['n'])})"  # one value, no spread
    return f"{mean_std(row, key)} ({int(row['n'])})"


def _one_target_column(test: pd.DataFrame) -> pd.DataFrame:
    """The test table with its per-scenario target columns as one, whose cells say the target; Setup last."""
    targets = [c for c in test if c.startswith(TARGET)]
    test["Target met on every split"] = [_target_met(row, targets) for _, row in test.iterrows()]
    test["Setup"] = test.pop("Setup")  # last, as in every table
    return test.drop(columns=targets)


def _target_met(row: pd.Series, targets: list[str]) -> str:
    """The one target cell of a row among the target columns, with its target: 'yes (≤ 0.55 × LS)'."""
    for column in targets:
        if pd.notna(row[column]):
            found = row[column]
            return found if found in NOT_SCORED else f"{found} ({column.removeprefix(TARGET)})"
    return "--"


def _drift_cell(row: pd.Series) -> str:
    """One split's test drift ÷ LS: mean ± std over seeds, an ensemble's one value, '--' for runs without it."""
    if pd.isna(row.get("nav_drift_ratio_mean")):
        return "--"
    if row["kind"] == "ensemble" or row.get("n") == 1:
        return f"{row['nav_drift_ratio_mean']:.2f}"
    return f"{row['nav_drift_ratio_mean']:.2f} ± {row['nav_drift_ratio_std']:.2f}"


def _nav_cells(rows: pd.DataFrame, splits: list[str], undefined: bool) -> dict[str, str]:
    """The worst test trajectory's drift ÷ LS over the splits (and its split), the mean final drift over the splits."""
    if undefined:
        return dict.fromkeys(NAV_CELLS, "undefined")
    worst = rows.reindex(splits)["nav_drift_ratio_worst_mean"].astype(float)
    means = split_means(rows, splits)
    return dict(zip(NAV_CELLS, ["--" if worst.isna().any() else f"{worst.max():.2f} ({worst.idxmax()})",
                                number(means["nav_drift_final_m_mean"], 1)], strict=True))


def worse_cell(rows: pd.DataFrame, splits: list[str]) -> str:
    """On how many test trajectories an estimator is worse than the Kalman filter.

    Args:
        rows: its rows, indexed by split, with worse_kf and compared_kf.
        splits: the table's splits (beyond_numbers.beyond_splits).

    Returns:
        e.g. '1 of 6 (T9)' over the test trajectories of all splits; '--' for the filter itself or where a split has
        no per-trajectory scores.
    """
    scored = [rows.loc[s] for s in splits if s in rows.index]
    if len(scored) < len(splits) or any(pd.isna(r.get("compared_kf")) for r in scored):
        return "--"
    worse = [t for r in scored for t in r["worse_kf"].split()]
    compared = sum(int(r["compared_kf"]) for r in scored)
    return f"{len(worse)} of {compared}" + (f" ({', '.join(worse)})" if worse else "")


def verdict(rows: pd.DataFrame, splits: list[str], undefined: bool) -> str:
    """Whether an estimator meets its scenario's target on every split.

    Args:
        rows: its rows, indexed by split, with target_met.
        splits: the table's splits (beyond_numbers.beyond_splits).
        undefined: it cannot run in this scenario.

    Returns:
        'yes'; 'no: S2, S3 not scored' (the splits that miss it, then those without a score); '--' where no split
        is scored; 'undefined'.
    """
    if undefined:
        return "undefined"
    met = rows["target_met"].reindex(splits)  # NA: a split without runs, or not scored
    scored = met.dropna().astype(bool)
    if scored.empty:
        return "--"
    missed = [*scored.index[~scored], *(f"{s} not scored" for s in met.index[met.isna()])]
    return "no: " + ", ".join(missed) if missed else "yes"
