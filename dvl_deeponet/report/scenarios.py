"""What the studies beyond the paper (beyond, loto) share: the scenarios and their order, an estimator's name within
one scenario, the rows' order, a reference looked up per row, the ÷ LS cell and one estimator's Setup over its
splits or folds."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .aggregate import label, number
from .departures import PAPER, cell, departures
from .specs import rank_of, ranks

SCENARIOS = ["I", "II", "III"]  # the variants, in the tables' order
OTHER = 9  # where a variant outside SCENARIOS goes: after them


def scenario_label(row: pd.Series, table: pd.DataFrame, keys: list[str]) -> str:
    """An estimator's name told apart from the others of its scenario only: the scenario is a column of its own.

    Args:
        row: the estimator's row of `table`.
        table: the rows of every scenario, with model, variant and the estimator keys.
        keys: the runs' estimator keys (specs.estimator_keys).

    Returns:
        aggregate.label within the row's scenario, the model, variant and split left out of the keys.
    """
    told_apart = [k for k in keys if k not in ("model", "variant", "split") and k in table]
    return label(row, table[table["variant"] == row["variant"]], told_apart)


def scenarios_in(variants: pd.Series) -> list[str]:
    """The scenarios among some variants.

    Args:
        variants: the variant of each row (or run).

    Returns:
        The SCENARIOS among them, in SCENARIOS' order.
    """
    present = set(variants)
    return [v for v in SCENARIOS if v in present]


def in_scenario_order(table: pd.DataFrame, runs: pd.DataFrame, **then: pd.Series) -> pd.DataFrame:
    """The rows ordered by scenario, then by the model's rank, then by further keys.

    Args:
        table: the rows, with variant and model.
        runs: the study's runs, whose config ranks the models (model.order.beyond).
        **then: the further keys, in the order they count, one value per row of `table`.

    Returns:
        The rows in that order (stable: rows equal on every key keep theirs), indexed from 0.
    """
    order = pd.DataFrame({"v": table["variant"].map(lambda v: SCENARIOS.index(v) if v in SCENARIOS else OTHER),
                          "m": rank_of(table["model"], ranks(runs, "beyond")), **then})
    return table.loc[order.sort_values(list(order), kind="stable").index].reset_index(drop=True)


def looked_up(values: pd.Series, table: pd.DataFrame, keys: list[str]) -> pd.Series:
    """Each row's value of a reference (e.g. LS's VRMSE of the same scenario and split).

    Args:
        values: the reference's values, indexed by `keys`.
        table: the rows, with the columns `keys`.
        keys: the columns that say which value is a row's.

    Returns:
        The value at each row's keys, NaN where the reference has none, indexed as `table`.
    """
    found = [values.get(key, np.nan) for key in zip(*(table[k] for k in keys), strict=True)]
    return pd.Series(found, index=table.index, dtype=float)


def ratio_cell(row: pd.Series, variant: str) -> str:
    """The ÷ LS cell of one row.

    Args:
        row: the row, with model and ratio_ls.
        variant: its scenario.

    Returns:
        'undefined (no LS)' under variant III, '1 (reference)' for LS itself, else the ratio to 2 digits.
    """
    if variant == "III":
        return "undefined (no LS)"
    return "1 (reference)" if row["model"] == "ls" else number(row["ratio_ls"], 2)


def setup_over_splits(rows: pd.DataFrame) -> str:
    """One estimator's Setup over its splits or folds.

    Args:
        rows: its rows, with the Setup text of each in `setup` (if any).

    Returns:
        Every departure of any row once, 'paper' if none, '--' for an estimator without runs.
    """
    cells = rows["setup"].dropna() if "setup" in rows else pd.Series(dtype=object)
    cells = cells[cells != ""]
    return ("; ".join(departures(cells)) or PAPER) if len(cells) else cell(None)
