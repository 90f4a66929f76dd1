"""The passes every estimator goes through once it is kept, trained or not: validation VRMSE, the test scores over
the test trajectories and per trajectory (eqs. 45-49), and the predictions. Plain torch, in eval mode without
gradients: a run that fits nothing needs no Lightning, and a trained one is scored by the same code."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import pandas as pd
import torch
from torch import nn

from ..models.covariance import check_covariance
from .batched import VRMSE, velocity_metrics
from .predictions import prediction_table
from .uncertainty import uncertainty_scores

Batch = dict[str, torch.Tensor]
IDENTITY = ("traj", "t", "v", "mask")  # what identifies each predicted epoch, beside v_hat


@contextmanager
def evaluating(model: nn.Module) -> Iterator[Callable[[Batch], torch.Tensor]]:
    """`model` in eval mode (dropout off) and without gradients while it predicts; its mode as it was after."""
    was = model.training
    model.eval()
    try:
        with torch.no_grad():
            yield model
    finally:
        model.train(was)


def predict(model: nn.Module, batches: Iterable[Batch]) -> list[Batch]:
    """v_hat of every batch and, where the estimator reports one, its covariance (checked: finite and positive
    definite wherever v_hat is defined), with what identifies each epoch (trajectory, t, v and the beam mask).

    Args:
        model: the estimator (Estimator.estimate: batch -> v_hat (N, 3) m/s, covariance (N, 3, 3) or None).
        batches: the batches of one subset, in order.

    Returns:
        One record a batch: {"v_hat", "traj", "t", "v", "mask"}, and "cov" with a covariance.

    Raises:
        InputError: a covariance that is not one (models.covariance.check_covariance).
    """
    records = []
    with evaluating(model) as estimator:
        for batch in batches:
            v_hat, P = estimator.estimate(batch)
            record = {"v_hat": v_hat} | {k: batch[k] for k in IDENTITY}
            if P is not None:
                check_covariance(P, v_hat, estimator.name)
                record["cov"] = P
            records.append(record)
    return records


def predictions_table(records: Sequence[Batch]) -> pd.DataFrame:
    """Records of `predict` as the predictions table (scoring.predictions), with each epoch's current beam mask."""
    p = {k: torch.cat([b[k] for b in records]).numpy() for k in records[0]}
    return prediction_table(p["traj"], p["t"], p["v"], p["v_hat"], p["mask"][:, -1], p.get("cov"))


def covariance_scores(records: Sequence[Batch], prefix: str, trajectories: Sequence[int] = ()) -> dict[str, float]:
    """The uncertainty scores (scoring.uncertainty) of records with a covariance, over their epochs with a defined
    estimate and per trajectory of `trajectories`: {prefix<name>, prefix T<i>/<name>}; {} without one."""
    if not records or "cov" not in records[0]:
        return {}
    v_hat, P, v, traj = (torch.cat([r[k] for r in records]) for k in ("v_hat", "cov", "v", "traj"))
    defined = torch.isfinite(v_hat).all(-1)
    scores = {f"{prefix}{k}": x for k, x in uncertainty_scores(v_hat[defined], P[defined], v[defined]).items()}
    for i in trajectories:
        rows = defined & (traj == i)
        if rows.any():
            scores |= {f"{prefix}T{i}/{k}": x for k, x in uncertainty_scores(v_hat[rows], P[rows], v[rows]).items()}
    return scores


def validation_vrmse(records: Sequence[Batch]) -> float:
    """VRMSE over every validation epoch predicted (eq. 45): what model selection minimizes."""
    score = VRMSE()
    for record in records:
        score.update(record["v_hat"], record["v"])
    return float(score.compute())


@dataclass
class Tested:
    """What the test pass gave.

    Args:
        scores: test/<metric> over every test epoch (scoring.batched.velocity_metrics).
        trajectories: test/T<i>/<metric> of each test trajectory.
        records: the predictions, one record a batch (`predict`).
    """

    scores: dict[str, float]
    trajectories: dict[str, float]
    records: list[Batch]


def test_pass(model: nn.Module, batches: Iterable[Batch], trajectories: Sequence[int]) -> Tested:
    """Score `model` on the test batches: the velocity metrics overall and per test trajectory, and its predictions.

    Args:
        model: the kept estimator.
        batches: the test batches.
        trajectories: the split's test trajectory ids (a trajectory without an epoch in the batches has no scores).

    Returns:
        The Tested scores and predictions.
    """
    records = predict(model, batches)
    overall = velocity_metrics("test/")
    per = {i: velocity_metrics(f"test/T{i}/") for i in trajectories}
    seen = set()
    for record in records:
        overall.update(record["v_hat"], record["v"])
        for i, metrics in per.items():
            rows = record["traj"] == i
            if rows.any():
                metrics.update(record["v_hat"][rows], record["v"][rows])
                seen.add(i)
    scores = {key: float(value) for key, value in overall.compute().items()}
    by_trajectory = {key: float(value) for i in sorted(seen) for key, value in per[i].compute().items()}
    uncertainty = covariance_scores(records, "test/", sorted(seen))
    by_trajectory |= {k: x for k, x in uncertainty.items() if k.startswith("test/T")}
    scores |= {k: x for k, x in uncertainty.items() if not k.startswith("test/T")}
    return Tested(scores, by_trajectory, records)
