"""The paper's published numbers (paper.csv) and setup (paper_setup.yaml), as shipped beside this module."""

from __future__ import annotations

from functools import cache
from importlib import resources

import numpy as np
import pandas as pd
from omegaconf import OmegaConf

KEYS = ["variant", "split", "window"]  # besides the row: where paper.csv leaves one empty, it holds for any


@cache
def published() -> pd.DataFrame:
    """paper.csv: one published value a row (table, variant, split, row, window, metric, value)."""
    with (resources.files(__package__) / "paper.csv").open() as file:
        return pd.read_csv(file, comment="#", dtype={"table": str, "variant": str, "split": str, "row": str,
                                                      "window": "Int64", "metric": str, "value": float})


@cache
def setup() -> dict:
    """paper_setup.yaml: the paper's settings, the seed protocol and the early-stopping param."""
    text = (resources.files(__package__) / "paper_setup.yaml").read_text(encoding="utf-8")
    return OmegaConf.to_container(OmegaConf.create(text))


def entries(table: str, metric: str | None = None) -> pd.DataFrame:
    """The paper's values of one table (e.g. 'Table 4', 'Fig. 5'), of one metric if given."""
    values = published()
    values = values[values["table"] == table]
    return values if metric is None else values[values["metric"] == metric]


def setting(table: str) -> tuple[str, str]:
    """The (variant, split) a table of the paper reports."""
    [(variant, split)] = entries(table)[["variant", "split"]].drop_duplicates().itertuples(index=False)
    return variant, split


def attach(frame: pd.DataFrame, table: str, metrics: list[str], rows: dict[str, str] | None = None) -> pd.DataFrame:
    """frame with a `<metric>_paper` column per metric: the paper's value of the row's model in the row's setting.

    rows: the paper's row of a model where it is not the model's own key (e.g. ELC's two assumptions).
    """
    for metric in metrics:
        values = entries(table, metric)
        column = pd.Series([value(values, row, (rows or {}).get(row["model"], row["model"]))
                            for _, row in frame.iterrows()], index=frame.index, dtype=float)
        # Whole numbers stay integers where every row has one (VAF 84, as the paper prints it, not 84.0).
        whole = len(column) and column.notna().all() and column.eq(column.round()).all()
        frame[f"{metric}_paper"] = column.astype("int64") if whole else column
    return frame


def value(values: pd.DataFrame, row: pd.Series, paper_row: str) -> float:
    """The one value of `values` for a table row (NaN if none): a run in another setting gets none."""
    match = values["row"] == paper_row
    for key in KEYS:
        if key in row and pd.notna(row[key]):  # a row without the key (e.g. an average over splits): any
            match &= values[key].isna() | (values[key] == row[key])
    found = values.loc[match.astype(bool), "value"]
    return float(found.iloc[0]) if len(found) else np.nan
