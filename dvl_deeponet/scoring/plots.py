"""Figures (matplotlib, Agg backend): what a run or a report shows a person."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .predictions import PRED, TRUE  # noqa: E402


def vae(frame: pd.DataFrame) -> np.ndarray:
    """VAE_i = ||v_hat(t_i) - v(t_i)||_2 (eq. 45) of each row of a predictions frame.

    Args:
        frame: a predictions table (predictions.prediction_table).

    Returns:
        (rows,) in m/s.
    """
    err = frame[PRED].to_numpy() - frame[TRUE].to_numpy()
    return np.linalg.norm(err, axis=1)


def vae_over_time(frame: pd.DataFrame, title: str) -> plt.Figure:
    """VAE against time for one test trajectory (the paper's Fig. 4 for a single run).

    Args:
        frame: the trajectory's rows of a predictions table.
        title: the figure's title.

    Returns:
        The figure.
    """
    fig, ax = plt.subplots(figsize=(8, 3.2), layout="constrained")
    ax.plot(frame["t"], vae(frame), lw=0.9)
    ax.set(xlabel="time [s]", ylabel="VAE [m/s]", title=title)
    ax.grid(alpha=0.3)
    return fig
