"""The run spec read back from the runs' tags (runspec.tags): whether a run trains, the keys that tell its estimator
from another, the estimator's display name and its rank in a table's rows."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import pandas as pd
from omegaconf import DictConfig, OmegaConf

from .. import conf
from ..config.runspec import DISPLAY_TAG, KEYS_TAG, ORDER_TAG, OUTSIDE_KEYS, RUN_KEYS, TRAINED_TAG

UNRANKED = math.inf  # a model without a rank in a table, or a run logged before ranks: after the ranked ones


@cache
def least_squares() -> DictConfig:
    """conf/model/ls.yaml: the report writes LS's rows itself where LS is undefined, with no LS run to read."""
    return OmegaConf.load(Path(conf.__file__).parent / "model" / "ls.yaml")


def trained(runs: pd.DataFrame) -> pd.Series:
    """Whether each run trained its estimator (the tag `trained`, read as logged or unprefixed)."""
    tag = next((runs[c] for c in (f"tags.{TRAINED_TAG}", TRAINED_TAG) if c in runs), pd.Series(None, runs.index))
    return tag == "True"


def ranks(runs: pd.DataFrame, table: str) -> dict[str, float]:
    """{model: its rank among the rows of `table` (model.order.<table>)}: LS's from its config when it has no run."""
    column = f"tags.{ORDER_TAG.format(table)}"
    logged = pd.to_numeric(runs[column], errors="coerce") if column in runs else pd.Series(math.nan, runs.index)
    found = logged.groupby(runs["tags.model"]).first().dropna().to_dict() if len(runs) else {}
    return {"ls": float(least_squares().order[table]), **found}


def rank_of(models: pd.Series, ranked: dict[str, float]) -> pd.Series:
    """Each model's rank; UNRANKED for one without."""
    return models.map(lambda m: ranked.get(m, UNRANKED))


def merged(lists: list[list[str]]) -> list[str]:
    """One order of the keys that keeps each list's own (C3 linearization; a tie: the earlier list's key first)."""
    order, lists = [], [list(keys) for keys in lists if keys]
    while lists:
        heads = [keys[0] for keys in lists if not any(keys[0] in other[1:] for other in lists)]
        head = heads[0] if heads else lists[0][0]  # two lists in opposite orders: the first list's wins
        order.append(head)
        lists = [rest for rest in ([k for k in keys if k != head] for keys in lists) if rest]
    return order


def estimator_keys(runs: pd.DataFrame) -> list[str]:
    """RUN_KEYS, then the tags that tell estimators apart that the runs hold: every run's list (tag estimator_keys)
    merged in one order, the lists of models ranked first in the paper first."""
    lists = runs[f"tags.{KEYS_TAG}"]
    if len(runs):
        lists = lists.iloc[rank_of(runs["tags.model"], ranks(runs, "paper")).argsort(kind="stable")]
    tags = merged([keys.split(",") for keys in dict.fromkeys(lists)] or [list(OUTSIDE_KEYS)])
    return [*RUN_KEYS, *(k for k in tags if f"tags.{k}" in runs)]


def display(table: pd.DataFrame, model: str, variant: str | None = None) -> str:
    """The display name of `model` (in `variant`, where its rows there say) in `table`'s `display` column; LS's from
    its config; else the model's name (runs logged before the tag)."""
    rows = table[table["model"] == model] if DISPLAY_TAG in table else table.iloc[:0]
    if variant is not None and (rows["variant"] == variant).any():
        rows = rows[rows["variant"] == variant]
    names = rows[DISPLAY_TAG].dropna() if len(rows) else ()
    return str(names.iloc[0]) if len(names) else untagged(model)


def untagged(model: str) -> str:
    """The display name of a model no run tagged: LS's from its config, else the model's name."""
    return str(least_squares().display) if model == "ls" else str(model)


def with_display(frame: pd.DataFrame) -> pd.DataFrame:
    """The runs (tags unprefixed) with a display name each: its tag, else untagged()."""
    shown = frame[DISPLAY_TAG] if DISPLAY_TAG in frame else pd.Series(math.nan, frame.index, dtype=object)
    return frame.assign(**{DISPLAY_TAG: shown.fillna(frame["model"].map(untagged))})
