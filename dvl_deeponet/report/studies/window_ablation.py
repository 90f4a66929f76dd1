"""Fig. 5: DVL-DeepONet-I's VRMSE against the window W, as a table and a figure, beside the paper's text."""

from __future__ import annotations

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ...scoring.plots import plt
from ..aggregate import DRIFT, DRIFT_COLUMN, DRIFT_NOTE, MEAN_STD_NOTE, aggregate, mean_std, number, seeds_text
from ..departures import cell
from ..paper import attach, entries
from ..sentences import sentence
from ..study import Study, Tables

PAPER = "Fig. 5"


def window_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Fig. 5 as a table: VRMSE mean ± std per window W and its change against W = 2."""
    table = aggregate(runs, ["vrmse", DRIFT], named=False, varies=("window",))  # W is the swept variable here
    table = table.sort_values("window").reset_index(drop=True)
    base = table.loc[table["window"] == 2, "vrmse_mean"]
    base = base.iloc[0] if len(base) else np.nan
    table["improvement_vs_w2"] = (base - table["vrmse_mean"]) / base * 100
    return attach(table, PAPER, ["vrmse"])


def window_display(table: pd.DataFrame) -> pd.DataFrame:
    """Fig. 5's table as text cells."""
    return pd.DataFrame({
        "Estimator": table["estimator"], "W": table["window"].astype(str), "n": table["n"].astype(str),
        "VRMSE": [mean_std(row, "vrmse") for _, row in table.iterrows()],
        "VRMSE paper": [number(v, 3) for v in table["vrmse_paper"]],
        DRIFT_COLUMN: [mean_std(row, DRIFT) for _, row in table.iterrows()],
        "vs W=2 (%)": [number(v, 1) for v in table["improvement_vs_w2"]],
        "Setup": [cell(v) for v in table["setup"]],
    })


def window_note(table: pd.DataFrame) -> str:
    """The paper's reading of Fig. 5 beside the measured one."""
    best = table.loc[table["vrmse_mean"].idxmin()]
    paper = entries(PAPER).pivot(index="window", columns="metric", values="value")
    top = paper["vrmse"].idxmin()
    return sentence("window_ablation.measured", window=best["window"], vrmse=best["vrmse_mean"],
                    improvement=number(best["improvement_vs_w2"], 1), paper_window=top,
                    paper_vrmse=paper.loc[top, "vrmse"], paper_improvement=paper.loc[top, "improvement_vs_w2"],
                    paper_w2=paper.loc[2, "vrmse"])


def window_figure(table: pd.DataFrame) -> plt.Figure:
    """Fig. 5: VRMSE against W, mean ± std over seeds, with the paper's two reported points."""
    paper = entries(PAPER, "vrmse")
    fig, ax = plt.subplots(figsize=(6, 3.6), layout="constrained")
    ax.errorbar(table["window"], table["vrmse_mean"], yerr=table["vrmse_std"], marker="o", capsize=3,
                label=f"measured: mean ± std over {seeds_text(table['n'])} seeds")
    ax.plot(paper["window"].astype(int).tolist(), paper["value"].tolist(), "x", color="C3", ms=9, mew=2,
            label="paper (text)")
    ax.set(xlabel="window W [DVL epochs]", ylabel="VRMSE [m/s]", xticks=table["window"],
           title="Fig. 5: DVL-DeepONet-I, VRMSE against window size (S1)")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig


def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
    """Fig. 5's table, notes and figure."""
    numbers = window_table(runs)
    notes = [MEAN_STD_NOTE, window_note(numbers), sentence("window_ablation.change"), DRIFT_NOTE]
    return Tables(numbers, window_display(numbers), notes, {"fig5_window.png": window_figure(numbers)})


WINDOW_ABLATION = Study("window_ablation", "Fig. 5. Window ablation: DVL-DeepONet-I VRMSE against the window W, "
                        "split S1", build, order=6)
