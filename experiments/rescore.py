"""Score trained runs again on other test inputs, with their own weights and normalization.

    python experiments/rescore.py --study protocols --protocol authors [--variant III] [--store URI]

For every FINISHED run of the study (and protocol, variant), the kept checkpoint is tested on:
- `as run`: the run's own test inputs, rebuilt here (must equal its logged test/vrmse: a check of this script);
- `local clock`: the trunk reads each test epoch's time since its trajectory's start (data.clock=local), normalized
  with the run's own (global-clock) statistics;
- `constant clock`: the trunk reads the training mean time for every epoch (tau = 0);
- `test outages` and `test full beams` (partial-beam runs): the test trajectories with this project's outages (1-2
  beams removed every second epoch, as the paper's text says), and with all four beams (as the authors' notebook
  tests); one of the two is the run's own test.
A model that reads trajectory identity from the global clock loses accuracy without it. Each score is logged into
its run as the metric rescore/<score>/vrmse (the report's protocols study reads them); prints the table (mean and
std over seeds per row) and writes it, with one row per run, to --out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from dvl_deeponet.data.datamodule import AkitDataModule
from dvl_deeponet.data.inputs import make_samples
from dvl_deeponet.errors import UserError
from dvl_deeponet.inference.loading import Loaded, load_run
from dvl_deeponet.scoring.metrics import vrmse

SCORES = ("as run", "local clock", "constant clock", "test outages", "test full beams")


def test_vrmse(estimator, samples: dict[str, torch.Tensor]) -> float:
    """The VRMSE (eq. 47, scoring.metrics.vrmse) of the estimator's velocities on test samples.

    Args:
        estimator: a run's estimator.
        samples: test samples of the batch contract, with the target v.

    Returns:
        The VRMSE, m/s: the run's own test/vrmse on the run's own test inputs."""
    with torch.no_grad():
        return vrmse(estimator(samples), samples["v"])


def rescored(loaded: Loaded) -> dict[str, float]:
    """The kept checkpoint's test VRMSE on each of SCORES (outages: partial-beam variants only)."""
    cfg, normalizer, estimator = loaded.config, loaded.normalizer, loaded.estimator
    out = {}
    for score in SCORES:
        data = OmegaConf.to_container(cfg.data, resolve=True)
        data.pop("_target_")  # the class is this one: no target of a logged config is instantiated
        if score == "local clock":
            data["clock"] = "local"
        if score.startswith("test "):
            if not cfg.variant.partial_beams:
                continue
            data["outage"]["subsets"] = ["test"] if score == "test outages" else []
        datamodule = AkitDataModule(**data, seed=cfg.seed)
        datamodule.setup()
        test = {i: datamodule.epoch_inputs(i) for i in datamodule.split["test"]}
        samples = make_samples(test, normalizer, datamodule.window, datamodule.eval_from, datamodule.use_imu)
        if score == "constant clock":
            samples["tau"] = torch.zeros_like(samples["tau"])
        out[score] = test_vrmse(estimator, samples)
    return out


def main(argv: list[str] | None = None) -> None:
    """The script: rescore the study's runs, log the scores into them, print and write the table; a user error is one
    `error:` line and exit status 2."""
    try:
        rescore(argv)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def rescore(argv: list[str] | None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--study", default="protocols")
    parser.add_argument("--protocol", default="authors", help="tag protocol ('ours': runs without the tag)")
    parser.add_argument("--variant", default=None)
    parser.add_argument("--split", default=None, help="e.g. S1, or a LOTO fold L4")
    parser.add_argument("--store", default=None, help="MLflow tracking URI (default: MLflow's)")
    parser.add_argument("--ablations", action="store_true", help="also the runs of conf/ablation/ (tag ablation)")
    parser.add_argument("--out", default="reports/rescore.csv")
    args = parser.parse_args(argv)
    uri = args.store or mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(uri)
    client = MlflowClient(uri)
    query = [f"tags.study = '{args.study}'", "attributes.status = 'FINISHED'"]
    if args.protocol != "ours":
        query.append(f"tags.protocol = '{args.protocol}'")
    for key in ("variant", "split"):
        if getattr(args, key):
            query.append(f"tags.{key} = '{getattr(args, key)}'")
    runs = mlflow.search_runs(search_all_experiments=True, filter_string=" and ".join(query))
    if args.protocol == "ours" and "tags.protocol" in runs:
        runs = runs[runs["tags.protocol"].isna()]
    runs = runs[runs["tags.trained"] == "True"]
    if not args.ablations and "tags.ablation" in runs:
        runs = runs[runs["tags.ablation"].isna()]
    rows = []
    for _, run in runs.iterrows():
        # as every reader of a run: its config as data, allow-listed targets, its checkpoint as tensors only
        loaded = load_run(run.run_id, uri)  # a global-clock run too: it is scored on A-KIT's own trajectories
        cfg, scores = loaded.config, rescored(loaded)
        logged = run["metrics.test/vrmse"]
        if not np.isclose(scores["as run"], logged, rtol=0, atol=1e-5):
            raise SystemExit(f"run {run.run_id}: rebuilt test VRMSE {scores['as run']:.6f} differs from the logged "
                             f"{logged:.6f}: the rescoring does not rebuild the run's test inputs")
        for score, value in scores.items():
            if score != "as run":
                client.log_metric(run.run_id, f"rescore/{score.replace(' ', '_')}/vrmse", value)
        rows.append({"run_id": run.run_id, "variant": cfg.variant.name, "split": cfg.split.name,
                     "window": cfg.data.window, "seed": cfg.seed, **scores})
    table = pd.DataFrame(rows)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False)
    summary = table.groupby(["variant", "split", "window"])[[s for s in SCORES if s in table]].agg(["mean", "std"])
    print(summary.to_string(float_format=lambda x: f"{x:.4f}"))


if __name__ == "__main__":
    main()
