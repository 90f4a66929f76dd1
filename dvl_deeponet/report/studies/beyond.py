"""Beyond the paper: every estimator per scenario and split against least squares, seed ensembles, the targets, the
drift against LS and the validation pick.

The study in parts: its numbers (beyond_numbers.py), their text cells (beyond_cells.py), its notes (beyond_notes.py,
their sentences in notes.yaml) and its figures (beyond_figures.py).
"""

from __future__ import annotations

import pandas as pd
from omegaconf import DictConfig

from .. import nav
from ..scenarios import scenario_label as beyond_label
from ..study import Study, Tables
from .beyond_cells import beyond_display
from .beyond_figures import beyond_figures, beyond_points
from .beyond_notes import beyond_notes
from .beyond_numbers import beyond_table

# The study's parts that other modules and the tests read from it by its name (tests/test_runspec.py names
# estimators as this study does).
__all__ = ["BEYOND", "beyond_display", "beyond_label", "beyond_points", "beyond_table", "build"]

PARETO = "fig_beyond_pareto.png"


def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
    """The study's tables, notes and figures.

    Args:
        runs: the study's FINISHED runs (report.runs.find_runs).
        cfg: the report's config.

    Returns:
        The numbers, the test table's cells, the notes on targets and the validation pick (then what an ensemble
        left out), the figures, and the validation table.
    """
    rule = nav.select_rule(cfg)  # a bad select=... before any artifact is read
    numbers, problems = beyond_table(runs, cfg)
    cells, validation = beyond_display(numbers)
    points = beyond_points(numbers)
    figures = beyond_figures(numbers, points, runs, cfg)
    notes = [*beyond_notes(numbers, rule), *nav.front_notes(points)]
    if figures[PARETO] is not None:
        notes.append(nav.figure_note(PARETO, "mean over the splits", "splits"))
    return Tables(numbers, cells, [*notes, *problems], figures,
                  [("Validation VRMSE per split (model selection uses these only)", validation)])


BEYOND = Study("beyond", "Beyond the paper: test VRMSE of every estimator per scenario and split, against least "
               "squares", build, order=100)
