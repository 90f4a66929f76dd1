"""Runs -> one row per estimator: mean, std and n of its metrics over seeds, its name, its Setup; text cells."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .departures import describe
from .runs import integer_tag
from .sentences import sentence
from .specs import DISPLAY_TAG, display, estimator_keys, rank_of, ranks, with_display

DIGITS = {"vrmse": 3, "vmae": 3, "r2": 3, "vaf": 1, "rmse_x": 3, "rmse_y": 3, "rmse_z": 3, "val_vrmse": 3,
          "drift_pct": 2}
# The run metric test/drift_pct (drift.py) and its column beside VRMSE in every table.
DRIFT = "drift_pct"
DRIFT_COLUMN = "Drift (% of distance)"
DRIFT_NOTE = sentence("common.drift")
LS_UNDEFINED = sentence("common.ls_undefined")  # why LS has no row under variant III
MEAN_STD_NOTE = sentence("common.mean_std")


def estimators(runs: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """The runs with plain column names (tags and test metrics unprefixed), a display name each, and the keys of
    one estimator (specs.estimator_keys)."""
    keys = estimator_keys(runs)
    frame = with_display(runs.rename(columns=lambda c: c.removeprefix("tags.").removeprefix("metrics.test/")))
    frame["window"] = integer_tag(frame, "window")
    return frame, keys


def aggregate(runs: pd.DataFrame, metrics: list[str], named: bool = True, varies: tuple[str, ...] = ()) -> pd.DataFrame:
    """Mean, std (over seeds, ddof 1; 0 for a single run), n and Setup of each metric per estimator.

    named: the estimator's name says the window when one model ran at several (off where W is a column);
    varies: the settings the study sweeps, which are no departure from the paper's setup there.
    """
    frame, keys = estimators(runs)
    # A metric added later (e.g. drift_pct) is missing from older runs: empty there, '--' in the tables.
    frame = frame.assign(**{m: np.nan for m in metrics if m not in frame})
    grouped = frame.groupby(keys, dropna=False)
    table = grouped[metrics].mean().add_suffix("_mean").join(grouped[metrics].std().fillna(0.0).add_suffix("_std"))
    table["n"] = grouped.size()
    table[DISPLAY_TAG] = grouped[DISPLAY_TAG].first()  # one per estimator; specs.display reads it
    table["setup"] = [describe(group, varies) for _, group in grouped]  # groups come in the table's order
    table = table.reset_index()
    told_apart = [k for k in keys[1:] if k != "split" and (named or k != "window")]
    table["estimator"] = [label(row, table, told_apart) for _, row in table.iterrows()]
    table["_order"] = rank_of(table["model"], ranks(runs, "paper"))  # model.order.paper
    return table.sort_values(["split", "_order", "window"]).drop(columns="_order").reset_index(drop=True)


def label(row: pd.Series, table: pd.DataFrame, keys: list[str]) -> str:
    """The estimator's display name (model.display), plus the keys that tell apart two rows of the same model."""
    name = display(table, row["model"], row["variant"])
    same = table[table["model"] == row["model"]]
    differing = [k for k in keys if same[k].nunique(dropna=False) > 1]
    return name + "".join(f" {k}={row[k]}" for k in differing if not pd.isna(row[k]))  # untagged: the plain name


def mean_std(row: pd.Series, key: str) -> str:
    """'mean ± std' over the seeds; the value alone for a single run, which has no spread to show; '--' for none."""
    if pd.isna(row.get(f"{key}_mean")):
        return "--"
    mean = f"{row[f'{key}_mean']:.{DIGITS[key]}f}"
    return mean if row.get("n") == 1 else f"{mean} ± {row[f'{key}_std']:.{DIGITS[key]}f}"


def number(value, digits: int) -> str:
    """A value rounded to digits, '--' where there is none."""
    return "--" if value is None or pd.isna(value) else f"{value:.{digits}f}"


def seeds_text(n: pd.Series) -> str:
    """How many seeds: one number, or the range over the rows."""
    return str(n.min()) if n.min() == n.max() else f"{n.min()}-{n.max()}"
