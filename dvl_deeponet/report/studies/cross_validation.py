"""Table 8: the noise-resilient scenario per split, per-axis VRMSE and the improvement over least squares."""

from __future__ import annotations

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ..aggregate import DRIFT, DRIFT_COLUMN, DRIFT_NOTE, MEAN_STD_NOTE, aggregate, mean_std, number
from ..departures import cell
from ..paper import attach
from ..sentences import sentence
from ..study import Study, Tables
from ..tracks import tracks_figure

PAPER = "Table 8"


def cross_validation_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Table 8: per split VRMSE_x/y/z mean ± std and the VRMSE improvement over LS, plus its average."""
    table = aggregate(runs, ["rmse_x", "rmse_y", "rmse_z", "vrmse", DRIFT])
    ls = table[table["model"] == "ls"].groupby("split")["vrmse_mean"].first()
    # Improvement over the LS of the same split, from the means: (LS - row) / LS x 100.
    table["improvement"] = np.where(table["model"] == "ls", np.nan,
                                    (table["split"].map(ls) - table["vrmse_mean"]) / table["split"].map(ls) * 100)
    table = attach(table, PAPER, ["rmse_x", "rmse_y", "rmse_z", "improvement"])
    learned = table[table["model"] != "ls"]
    average = learned.groupby(["model", "estimator"], sort=False)["improvement"].mean().reset_index()
    average["split"] = "average"
    average = attach(average, PAPER, ["improvement"])
    return pd.concat([table, average], ignore_index=True)


def cross_validation_display(table: pd.DataFrame) -> pd.DataFrame:
    """Table 8 as text cells; the LS rows are the reference (N/A), the last rows the average improvement."""
    rows = []
    for _, row in table.iterrows():
        average = row["split"] == "average"
        cells = {"Split": "Avg." if average else row["split"], "Estimator": row["estimator"],
                 "n": "" if average else str(int(row["n"]))}
        for axis in "xyz":
            cells[f"VRMSE_{axis}"] = "" if average else mean_std(row, f"rmse_{axis}")
            cells[f"VRMSE_{axis} paper"] = "" if average else number(row[f"rmse_{axis}_paper"], 3)
        cells[DRIFT_COLUMN] = "" if average else mean_std(row, DRIFT)
        cells["Improvement over LS (%)"] = "N/A" if row["model"] == "ls" else number(row["improvement"], 1)
        cells["Improvement paper"] = "N/A" if row["model"] == "ls" else number(row["improvement_paper"], 0)
        cells["Setup"] = "" if average else cell(row["setup"])
        rows.append(cells)
    return pd.DataFrame(rows)


def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
    """Table 8, its notes and the dead-reckoned tracks of the test trajectories."""
    numbers = cross_validation_table(runs)
    notes = [MEAN_STD_NOTE, sentence("cross_validation.improvement"), DRIFT_NOTE]
    figures = {"fig_tracks.png": tracks_figure(runs, cfg, "Table 8: dead-reckoned test tracks")}
    return Tables(numbers, cross_validation_display(numbers), notes, figures)


CROSS_VALIDATION = Study("cross_validation", "Table 8. Cross-validation of the noise-resilient scenario (variant I) "
                         "on S1, S2, S3", build, order=7)
