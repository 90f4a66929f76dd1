"""Tables 4-6: every estimator of one scenario against the paper's values and DVL-DeepONet's VRMSE gain; Fig. 4."""

from __future__ import annotations

import tempfile

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ...scoring.plots import plt, vae
from ..aggregate import (
    DIGITS,
    DRIFT,
    DRIFT_COLUMN,
    DRIFT_NOTE,
    LS_UNDEFINED,
    MEAN_STD_NOTE,
    aggregate,
    mean_std,
    number,
)
from ..departures import cell
from ..escape import console
from ..paper import attach, setting
from ..runs import logged_predictions
from ..sentences import sentence
from ..specs import display
from ..study import Study, Tables
from ..tracks import tracks_figure

METRICS = {"vrmse": "VRMSE", "vmae": "VMAE", "r2": "Mean R²", "vaf": "VAF (%)"}
# The paper has one ELC row and does not say which assumption it made: both assumptions are set beside it.
PAPER_ROWS = {"elc-zero_sway": "elc", "elc-last_velocity": "elc"}


def comparison_table(runs: pd.DataFrame, paper_table: str) -> pd.DataFrame:
    """One of Tables 4-6: metrics mean ± std over seeds, the paper's values, and DVL-DeepONet's VRMSE gain."""
    table = attach(aggregate(runs, [*METRICS, DRIFT]), paper_table, [*METRICS, "gain"], PAPER_ROWS)
    reference = [deeponet_reference(table, row) for _, row in table.iterrows()]
    # Gain of DVL-DeepONet over the row, from the means: (row - deeponet) / row x 100.
    table["gain"] = np.where(table["model"] == "deeponet", np.nan,
                             (table["vrmse_mean"] - reference) / table["vrmse_mean"] * 100)
    table["note"] = np.where(table["model"].isin(list(PAPER_ROWS)),
                             sentence("comparison.elc_row"), "")
    variant, split = setting(paper_table)
    if variant == "III" and not (table["model"] == "ls").any():  # partial beams: LS has no run to show
        undefined = {"estimator": display(table, "ls"), "model": "ls", "variant": variant, "split": split, "n": 0,
                     "note": f"undefined: {LS_UNDEFINED}"}
        table = pd.concat([pd.DataFrame([undefined]), table], ignore_index=True)
    return table


def deeponet_reference(table: pd.DataFrame, row: pd.Series) -> float:
    """VRMSE of the DVL-DeepONet of the row's scenario, split (and window, where it ran at several); else NaN."""
    same = table[(table["model"] == "deeponet") & (table["variant"] == row["variant"])
                 & (table["split"] == row["split"])]
    if same["window"].nunique() > 1:
        same = same[same["window"] == row["window"]]
    return float(same["vrmse_mean"].iloc[0]) if len(same) == 1 else np.nan


def comparison_display(table: pd.DataFrame) -> pd.DataFrame:
    """Tables 4-6 as text cells: 'mean ± std' with the paper's value in the next column."""
    rows = []
    for _, row in table.iterrows():
        undefined = str(row["note"]).startswith("undefined")
        cells = {"Estimator": row["estimator"], "n": "--" if undefined else str(int(row["n"]))}
        for key, name in METRICS.items():
            cells[name] = "undefined" if undefined else mean_std(row, key)
            cells[f"{name} paper"] = number(row.get(f"{key}_paper"), 0 if key == "vaf" else DIGITS[key])
            if key == "vrmse":  # not in the paper: no paper column
                cells[DRIFT_COLUMN] = "undefined" if undefined else mean_std(row, DRIFT)
        cells["VRMSE Gain (%)"] = "undefined" if undefined else number(row["gain"], 1)
        cells["Gain paper"] = number(row.get("gain_paper"), 0)
        cells["Setup"] = cell(row.get("setup"))
        rows.append(cells)
    return pd.DataFrame(rows)


def vae_figure(runs: pd.DataFrame, cfg: DictConfig) -> plt.Figure | None:
    """Fig. 4: VAE over time of each test trajectory (T4, T5), mean ± std band over the DVL-DeepONet-I seeds."""
    chosen = runs[(runs["tags.model"] == "deeponet") & (runs["tags.variant"] == "I")]
    frames = []
    with tempfile.TemporaryDirectory() as tmp:
        for run_id, seed in zip(chosen["run_id"], chosen["tags.seed"], strict=True):
            frame = logged_predictions(run_id, "test", tmp, cfg)
            if frame is None:
                print(console(f"note: run {run_id} has no test_predictions.csv; left out of Fig. 4"))
                continue
            frames.append(frame.assign(vae=vae(frame), seed=seed)[["trajectory", "t", "seed", "vae"]])
    if not frames:
        print("note: no DVL-DeepONet-I predictions to draw Fig. 4 from")
        return None
    stats = pd.concat(frames).groupby(["trajectory", "t"])["vae"].agg(["mean", "std", "count"]).reset_index()
    trajectories = sorted(stats["trajectory"].unique())
    fig, axes = plt.subplots(1, len(trajectories), figsize=(6 * len(trajectories), 3.4), sharey=True,
                             layout="constrained", squeeze=False)
    for ax, traj in zip(axes[0], trajectories, strict=True):
        rows = stats[stats["trajectory"] == traj]
        std = rows["std"].fillna(0.0)  # one seed: no spread to show
        ax.plot(rows["t"], rows["mean"], lw=1.0, label=f"mean over {rows['count'].max()} seeds")
        # VAE is a norm: the band stops at zero.
        ax.fill_between(rows["t"], (rows["mean"] - std).clip(lower=0), rows["mean"] + std, alpha=0.3, label="± std")
        ax.set(xlabel="time [s]", title=f"Test trajectory T{traj}")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("VAE [m/s]")
    axes[0][0].legend(loc="upper right")
    fig.suptitle("Fig. 4: velocity error of DVL-DeepONet-I (split S1)")
    return fig


def comparison(name: str, paper_table: str, title: str, order: int, fig4: bool = False) -> Study:
    """The study of one of Tables 4-6 (fig4: with the VAE figure of Table 4's scenario)."""
    def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
        numbers = comparison_table(runs, paper_table)
        notes = [MEAN_STD_NOTE, sentence("comparison.gain"), DRIFT_NOTE]
        notes += [f"{r.estimator}: {r.note}." for r in numbers.itertuples() if r.note]
        figures = {"fig4_vae_T4_T5.png": vae_figure(runs, cfg)} if fig4 else {}
        figures["fig_tracks.png"] = tracks_figure(runs, cfg, f"{paper_table}: dead-reckoned test tracks")
        return Tables(numbers, comparison_display(numbers), notes, figures)

    return Study(name, f"{paper_table}. {title}", build, order)


NOISE_RESILIENT = comparison("noise_resilient", "Table 4",
                             "Noise-resilient estimation: IMU + noisy DVL (variant I), split S1", 3, fig4=True)
DVL_ONLY = comparison("dvl_only", "Table 5", "DVL-only learning: four noisy beams, no IMU (variant II), split S1", 4)
BEAM_RECOVERY = comparison("beam_recovery", "Table 6",
                           "Beam measurement recovery: IMU + partial beams (variant III), split S1", 5)
