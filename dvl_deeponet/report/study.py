"""A study of the report, and the registry: every Study defined in a module of dvl_deeponet.report.studies."""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field

import pandas as pd
from omegaconf import DictConfig

from ..scoring.plots import plt
from . import studies


@dataclass
class Tables:
    """What a study makes of its runs: table.csv's numbers, the text cells of table.md/.tex, notes, figures.

    Cells, titles and notes are plain text, values from the runs in them as they were read: the writers escape them
    for each format (escape.py). A note already in Markdown is an escape.Markdown, its values escaped by its maker."""

    numbers: pd.DataFrame
    cells: pd.DataFrame
    notes: list[str]
    figures: dict[str, plt.Figure | None] = field(default_factory=dict)  # file name -> figure (None: not drawn)
    more: list[tuple[str, pd.DataFrame]] = field(default_factory=list)  # further (title, cells) tables


@dataclass(frozen=True)
class Study:
    """The runs tagged study=<name> (conf/experiment/<name>.yaml) -> Tables under OUT_DIR/<name>/."""

    name: str
    title: str
    build: Callable[[pd.DataFrame, DictConfig], Tables]
    order: int = 100  # where study=all puts it: the paper's order, studies of its own after


def registry() -> dict[str, Study]:
    """Every Study of the modules of dvl_deeponet.report.studies, by name, in report order."""
    found: dict[str, Study] = {}
    for module in pkgutil.iter_modules(studies.__path__, f"{studies.__name__}."):
        for study in vars(importlib.import_module(module.name)).values():
            if isinstance(study, Study):
                if found.setdefault(study.name, study) is not study:
                    raise ValueError(f"two studies named {study.name!r} in {studies.__name__}")
    return dict(sorted(found.items(), key=lambda item: (item[1].order, item[0])))
