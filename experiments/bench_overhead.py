"""Framework overhead: DeepONet-I runs (S1) through dvl_deeponet.run against a plain PyTorch loop.

    python experiments/bench_overhead.py [--epochs 100] [--repeat 1] [--members 5] [OVERRIDES ...]

Both train the same model on the same tensors in this process, validate every epoch and keep the best
epoch, then test once; the framework run also does everything a user gets (Lightning, MLflow params,
per-epoch metrics, checkpoints, artifacts, the MLflow model, figures). Per repeat it times the plain loop,
one framework run, and `members` seeds trained as one vectorized model (members.py, one MLflow run each),
and prints the one-run ratio (framework / plain), the five-seed ratio (vectorized / (members x plain)), and
where the framework's time goes (its last repeat; start-up from a fresh interpreter).
"""

from __future__ import annotations

import argparse
import collections
import copy
import functools
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import lightning as L
import mlflow
import mlflow.tracking.fluent
import torch
from dvl_deeponet.conf import CONFIG_MODULE
from hydra import compose, initialize_config_module
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import open_dict

import dvl_deeponet.mlflow_model as mlflow_model
import dvl_deeponet.tracking.artifacts as artifacts
import dvl_deeponet.tracking.runs as runs
import dvl_deeponet.training.checkpoints as checkpoints
import dvl_deeponet.training.job as training
from dvl_deeponet.scoring.batched import VRMSE
from dvl_deeponet.tracking.store import prepare_store
from dvl_deeponet.training.build import build
from dvl_deeponet.training.module import physics_loss, velocity_loss


def plain_loop(cfg, phases: dict[str, float] | None = None) -> float:
    """The same training as the framework's, hand-written: AdamW, eq. 34 loss, best validation epoch, test.
    `phases` receives the time of its data set-up ("data") and of its training epochs ("training")."""
    begun = time.perf_counter()
    training.set_cpu(cfg)
    L.seed_everything(cfg.seed, verbose=False)
    datamodule, module = build(cfg)
    built = time.perf_counter()
    net, H = module.estimator, module.beam_matrix
    optimizer = instantiate(cfg.model.optimizer)(net.parameters())
    train, val, test = (datamodule.samples[s] for s in ("train", "val", "test"))
    n, bs = len(train["v"]), cfg.data.batch_size
    best, best_state = float("inf"), None
    for _ in range(cfg.trainer.max_epochs):
        net.train()
        for rows in torch.randperm(n).split(bs):
            batch = {k: v[rows] for k, v in train.items()}
            v_hat = net(batch)
            loss = (module.lambda_vel * velocity_loss(v_hat, batch["v"])  # eq. 34 with the run's own weights
                    + module.lambda_ls * physics_loss(v_hat, batch["y"], batch["mask"][:, -1], H))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        net.eval()
        with torch.no_grad():
            metric = VRMSE()
            metric.update(net(val), val["v"])
            score = metric.compute().item()
        if score < best:
            best, best_state = score, copy.deepcopy(net.state_dict())
    if phases is not None:
        phases.update(data=built - begun, training=time.perf_counter() - built)
    net.load_state_dict(best_state)
    with torch.no_grad():
        metric = VRMSE()
        metric.update(net(test), test["v"])
        return metric.compute().item()


# Where a framework run's time goes: (owner, attribute, part). What Lightning's loops, validation and per-epoch
# logging cost is what is left of trainer.fit after the checkpoints and the plain loop's training time. The
# checkpoints: each epoch's copied in memory (training.checkpoints.snapshot), the few written (last.ckpt every
# n-th epoch through Trainer.save_checkpoint, the kept ones at the end through checkpoints.write).
CHECKPOINTS = ("checkpoint writes", "checkpoint copies in memory")
PARTS = (
    (training, "build_parts", "data (read, inputs, windows)"),
    (L.Trainer, "fit", "fit"),
    (L.Trainer, "save_checkpoint", "checkpoint writes"),
    (checkpoints, "write", "checkpoint writes"),
    (checkpoints, "snapshot", "checkpoint copies in memory"),
    (mlflow, "start_run", "MLflow calls (run, params, config, datasets, end)"),
    (runs, "log_inputs", "MLflow calls (run, params, config, datasets, end)"),
    (mlflow.tracking.fluent, "end_run", "MLflow calls (run, params, config, datasets, end)"),
    (training, "test_pass", "test and predictions"),
    (training, "predict", "test and predictions"),
    (mlflow_model, "log_estimator_model", "MLflow model (pyfunc)"),
    (runs, "log_test_artifacts", "artifacts (predictions CSV, checkpoint, figures)"),
    (artifacts, "vae_over_time", "figures"),
    (mlflow, "log_figure", "figures"),
)


@contextmanager
def breakdown(spent: dict[str, float]):
    """Within: the time spent in each of PARTS, added up into `spent`."""
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in PARTS]

    def timed(function, part):
        @functools.wraps(function)
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[part] += time.perf_counter() - start
        return wrapper

    for (owner, name, part), (_, _, function) in zip(PARTS, saved, strict=True):
        setattr(owner, name, timed(function, part))
    try:
        yield
    finally:
        for owner, name, function in saved:
            setattr(owner, name, function)


def start_up(uri: str) -> dict[str, float]:
    """Seconds to import what a training run imports, and what the commands' --help imports, in fresh interpreters;
    beside them the floor no run avoids: importing its dependencies, and MLflow opening an existing store."""
    def fresh(code: str, setup: str = "pass") -> float:
        out = subprocess.run([sys.executable, "-c", f"{setup}; import time; t = time.perf_counter(); {code}; "
                              "print(time.perf_counter() - t)"], capture_output=True, text=True, check=True)
        return float(out.stdout.split()[-1])
    return {"import dvl_deeponet.training.job (what a run that fits nothing imports)": fresh(
                "import dvl_deeponet.training.job"),
            "import dvl_deeponet.training.job, .fit (what a training run imports)": fresh(
                "import dvl_deeponet.training.job, dvl_deeponet.training.fit"),
            "import dvl_deeponet.run, .report, .predict (what their --help loads)": fresh(
                "import dvl_deeponet.run, dvl_deeponet.report, dvl_deeponet.predict"),
            "its dependencies alone (import lightning, torchmetrics, mlflow)": fresh(
                "import lightning, torchmetrics, mlflow"),
            "MLflow opening the existing store (its schema check)": fresh(
                f"mlflow.MlflowClient({uri!r}).search_experiments()", setup="import mlflow")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        cfg = compose("config", return_hydra_config=True, overrides=[
            f"trainer.max_epochs={args.epochs}", "trainer.enable_progress_bar=false",
            f"logger.mlflow.tracking_uri=sqlite:///{tmp}/mlflow.db", f"hydra.run.dir={tmp}/run", *args.overrides])
        with open_dict(cfg):  # what @hydra.main sets up for a run: its output folder, and a job config
            cfg.hydra.runtime.output_dir = cfg.hydra.run.dir
            HydraConfig.instance().set_config(cfg)
            del cfg["hydra"]
        Path(HydraConfig.get().runtime.output_dir).mkdir(parents=True)
        members = cfg.copy()
        members.members = args.members
        plain_loop(cfg)  # warm-up: the data cache, torch kernels, imports
        # a store is created once, not per run: not part of a run's cost
        prepare_store(cfg.logger.mlflow.tracking_uri, cfg.logger.mlflow.experiment_name)
        times, phases = {"plain": [], "framework": [], "members": []}, {}
        for _ in range(args.repeat):
            start = time.perf_counter()
            plain = plain_loop(cfg, phases)
            times["plain"].append(time.perf_counter() - start)
            spent = collections.defaultdict(float)
            start, cpu, main_cpu = time.perf_counter(), time.process_time(), time.thread_time()
            with breakdown(spent):
                [framework] = training.train_and_test(cfg)
            times["framework"].append(time.perf_counter() - start)
            # CPU of the other threads (MLflow's writers): Python work that holds the GIL the training needs
            spent["other threads' CPU (MLflow writers; they hold the GIL too)"] = (
                time.process_time() - cpu - (time.thread_time() - main_cpu))
            start = time.perf_counter()
            stacked = training.train_and_test(members)
            times["members"].append(time.perf_counter() - start)
    span = {k: f"{min(v):.2f}-{max(v):.2f} s" if len(v) > 1 else f"{v[0]:.2f} s" for k, v in times.items()}
    one = [f / p for f, p in zip(times["framework"], times["plain"], strict=True)]
    five = [m / (args.members * p) for m, p in zip(times["members"], times["plain"], strict=True)]
    steps = args.epochs * -(-len(build(cfg)[0].samples["train"]["v"]) // cfg.data.batch_size)
    print(f"\nplain PyTorch loop, one seed:     {span['plain']} (test VRMSE {plain:.4f})")
    print(f"framework run, one seed:          {span['framework']} (test VRMSE {framework['test/vrmse']:.4f})")
    print(f"framework, {args.members} seeds vectorized:    {span['members']} (test VRMSE "
          + ", ".join(f"{s['test/vrmse']:.4f}" for s in stacked) + ")")
    print(f"ratio framework / plain, one run, per repeat:          {min(one):.2f}-{max(one):.2f}")
    print(f"ratio {args.members} vectorized / ({args.members} x plain), per repeat:      "
          f"{min(five):.2f}-{max(five):.2f}")
    lightning = spent["fit"] - sum(spent[part] for part in CHECKPOINTS) - phases["training"]
    rows = {"start-up: " + k: v for k, v in start_up(cfg.logger.mlflow.tracking_uri).items()} | {
        "data (plain loop: same)": spent["data (read, inputs, windows)"],
        f"Lightning, validation, logging ({steps} steps; fit - checkpoints - plain training)": lightning,
        **{k: v for k, v in spent.items() if k not in ("fit", "data (read, inputs, windows)")}}
    rows["artifacts (predictions CSV, checkpoint, figures)"] -= spent["figures"]  # figures on their own row
    print(f"\nwhere a framework run's time goes (last repeat; total {times['framework'][-1]:.2f} s, "
          f"plain {times['plain'][-1]:.2f} s of which {phases['training']:.2f} s training):")
    for part, seconds in rows.items():
        extra = f" ({1e3 * seconds / steps:.2f} ms a step)" if part.startswith("Lightning") else ""
        print(f"  {part:<72} {seconds:6.2f} s{extra}")


if __name__ == "__main__":
    main()
