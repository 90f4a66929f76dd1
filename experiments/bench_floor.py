"""The compute floor: what the training steps of make reproduce's studies cost on this machine with no framework.

    python experiments/bench_floor.py [--steps 20] [--studies beam_recovery,dvl_only] [OVERRIDES ...]

For every job of every study (conf/experiment/<study>.yaml, its sweep expanded as Hydra's basic sweeper does)
it decides as dvl_deeponet.training.job does whether the job trains, and which seeds as one vectorized model
(members.py), builds that job's data and modules (build.build) and times what no training loop can skip: a
step (the loss, eq. 34 or the estimator's own, backward, optimizer step) and one validation forward an epoch,
for one seed and, where the seeds are vectorized, for all of them. Summed over a study's runs (epochs x steps)
that is the study's training compute in one process; two processes at a time (make reproduce) get the
throughput of two copies of one step loop run at once, measured too. Nothing here is the framework's (the
mini-batches are even sliced beforehand): what a run costs beyond this floor is experiments/bench_overhead.py's.
"""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import lightning as L
import torch
from dvl_deeponet.conf import CONFIG_MODULE
from hydra import compose, initialize_config_module
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from dvl_deeponet.errors import VariantError
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.training.build import build
from dvl_deeponet.training.fit import member_modules
from dvl_deeponet.training.job import member_config, seed_block, set_cpu
from dvl_deeponet.training.members import MemberBatches, MemberStack, not_vectorizable

MAKEFILE = Path(__file__).resolve().parents[1] / "Makefile"
WARM_UP = 3  # steps before the clock starts: first-call allocations and kernel choices


class Job(NamedTuple):
    """A study job that trains, and its training compute: epochs x (steps x a step + a validation pass)."""

    study: str
    estimator: str
    variant: str
    window: int
    seeds: int  # trained as one vectorized model when > 1
    seconds: float
    overrides: list[str]


def reproduce_studies() -> list[str]:
    """The studies `make reproduce` runs (the Makefile's STUDIES)."""
    [line] = [line for line in MAKEFILE.read_text().splitlines() if line.startswith("STUDIES :=")]
    return line.split(":=")[1].split()


def sweep_jobs(study: str, overrides: list[str]) -> list[list[str]]:
    """The override lists of a study's jobs: the product of its sweeper params, as Hydra's basic sweeper runs it."""
    cfg = compose("config", overrides=[f"experiment={study}", *overrides], return_hydra_config=True)
    params = OmegaConf.to_container(cfg.hydra.sweeper.params, resolve=True)
    axes = []
    for override in OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in params.items()]):
        key = override.get_key_element()
        values = (override.sweep_string_iterator() if override.is_sweep_override()
                  else [override.get_value_element_as_str()])
        axes.append([f"{key}={value}" for value in values])
    return [[f"experiment={study}", *overrides, *job] for job in itertools.product(*axes)]


def training_unit(cfg):
    """(module, batches of one epoch, validation batches, how many times) the job trains, or None when it trains
    nothing. The module is the job's VelocityModule, trained once per seed of its block one after another where
    the estimator cannot be vectorized, or its seeds' MemberStack where train.train_and_test vectorizes them."""
    estimator = build_estimator(cfg)
    try:
        estimator.check_variant(cfg.variant.name)
    except VariantError:
        return None
    if not estimator.learnable or cfg.trainer.max_epochs == 0:
        return None
    seeds = seed_block(cfg)
    L.seed_everything(cfg.seed, verbose=False)
    datamodule, module = build(cfg)
    if len(seeds) == 1 or not_vectorizable(estimator):
        return module, list(datamodule.train_batches(cfg.seed)), list(datamodule.val_dataloader()), len(seeds)
    _, members = member_modules(cfg, module, seeds)
    batches = MemberBatches([datamodule.train_batches(s) for s in seeds], epoch=lambda: 0)
    return MemberStack(members), list(batches), list(datamodule.val_dataloader()), 1


def validate(module, batches) -> None:
    """One validation pass: the forward a run makes every epoch to select its kept epoch."""
    with torch.no_grad():
        for batch in batches:
            module.losses(batch, shared=True) if isinstance(module, MemberStack) else module(batch)


def train_step(module, optimizer, batch) -> None:
    """One optimizer step on `batch`: the framework's per-batch loss (eq. 34, per member, or the estimator's)."""
    loss = module.step_loss(batch)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


def seconds(module, batches, val_batches, steps: int) -> tuple[float, float]:
    """Seconds of one training step (mean of `steps`) and of one validation pass (mean of three)."""
    optimizer = module.configure_optimizers()
    module.train()
    cycle = itertools.cycle(batches)
    for i in range(WARM_UP + steps):
        if i == WARM_UP:
            start = time.perf_counter()
        train_step(module, optimizer, next(cycle))
    step = (time.perf_counter() - start) / steps
    module.eval()
    validate(module, val_batches)
    start = time.perf_counter()
    for _ in range(3):
        validate(module, val_batches)
    return step, (time.perf_counter() - start) / 3


def pair_throughput(job: list[str], probe_s: float) -> float:
    """Throughput of two processes training `job` at once over one alone (2.0: two free cores): each process
    imports and builds, then all start stepping together and count their steps for `probe_s` seconds."""
    def probe(count: int) -> float:
        runs = [subprocess.Popen([sys.executable, __file__, "--probe-seconds", str(probe_s), "--probe", *job],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for _ in range(count)]
        for run in runs:
            line = "(nothing)"
            while line and line.strip() != "ready":  # skip what it prints while it builds
                line = run.stdout.readline()
            if not line:
                raise RuntimeError(f"the throughput probe of {' '.join(job)} ended before it was ready")
        for run in runs:
            run.stdin.write("go\n")
            run.stdin.flush()
        return sum(float(run.communicate()[0].split()[-1]) for run in runs) / count
    return 2 * probe(1) / probe(2)


def probe_steps(job: list[str], probe_s: float) -> float:
    """One process of pair_throughput: seconds a step of `job`, stepping for `probe_s` seconds once told to."""
    cfg = compose("config", overrides=job)
    set_cpu(cfg)
    module, batches, _, _ = training_unit(cfg)
    optimizer, cycle, steps = module.configure_optimizers(), itertools.cycle(batches), 0
    print("ready", flush=True)
    sys.stdin.readline()
    start = time.perf_counter()
    while not steps or time.perf_counter() < start + probe_s:  # at least one step, however late it starts
        train_step(module, optimizer, next(cycle))
        steps += 1
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--studies", default=",".join(reproduce_studies()))
    parser.add_argument("--probe-seconds", type=float, default=5.0, help="seconds each process of the two-process "
                        "throughput probe steps")
    parser.add_argument("--probe", action="store_true", help=argparse.SUPPRESS)  # a process of pair_throughput
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        if args.probe:
            print(probe_steps(args.overrides, args.probe_seconds))
            return
        rows: list[Job] = []
        timed: dict[tuple, tuple[float, float]] = {}
        for study in args.studies.split(","):
            for job in sweep_jobs(study, args.overrides):
                cfg = compose("config", overrides=job)
                set_cpu(cfg)
                unit = training_unit(cfg)
                if unit is None:
                    continue
                module, batches, val, runs = unit
                members = len(module.val_vrmse) if isinstance(module, MemberStack) else 1
                key = (cfg.model.name, cfg.variant.name, cfg.data.window, members)  # what a step's cost depends on
                if key not in timed:
                    timed[key] = seconds(module, batches, val, args.steps)
                    if members > 1:  # the same estimator's one-seed step, for the vectorized ratio
                        one = member_config(cfg, cfg.seed)
                        one.members = 1
                        timed[key[:3] + (1,)] = seconds(*training_unit(one)[:3], args.steps)
                step, validation = timed[key]
                rows.append(Job(study, *key, runs * cfg.trainer.max_epochs * (len(batches) * step + validation), job))
        if not rows:
            print(f"no job of {args.studies} trains")
            return
        # Two processes share the cores differently for each kernel: probe the costliest one-seed job and the
        # costliest vectorized job, and take the better throughput (the lower floor).
        probes = {}
        for vectorized in (False, True):
            jobs = [row for row in rows if (row.seeds > 1) == vectorized]
            if jobs:
                job = max(jobs, key=lambda row: row.seconds)
                probes[f"{job.estimator} W={job.window} seeds={job.seeds}"] = pair_throughput(job.overrides,
                                                                                              args.probe_seconds)
        throughput = max(probes.values())
    print(f"\n{'study':<17} {'estimator':<20} {'var':<4} {'W':>3} {'seeds':>5} {'step ms':>8} "
          f"{'vs seeds x one':>14} {'jobs':>4} {'compute s':>10}")
    groups: dict[tuple, list[float]] = {}
    for row in rows:
        groups.setdefault(row[:5], []).append(row.seconds)
    totals: dict[str, float] = {}
    for (study, name, variant, window, members), jobs in groups.items():
        step = timed[name, variant, window, members][0]
        ratio = f"{step / (members * timed[name, variant, window, 1][0]):.2f}" if members > 1 else "-"
        totals[study] = totals.get(study, 0.0) + sum(jobs)
        print(f"{study:<17} {name:<20} {variant:<4} {window:>3} {members:>5} {1e3 * step:>8.2f} {ratio:>14} "
              f"{len(jobs):>4} {sum(jobs):>10.1f}")
    serial = sum(totals.values())
    print("\ntraining compute per study, one process: " + ", ".join(f"{k} {v:.0f} s" for k, v in totals.items()))
    print(f"all of them, one process:            {serial:.0f} s ({serial / 60:.1f} min)")
    print("two processes at once, throughput over one process alone: "
          + ", ".join(f"{name} {value:.2f}x" for name, value in probes.items()))
    print(f"two processes at a time (make reproduce): throughput {throughput:.2f}x one process, so at least "
          f"{serial / throughput:.0f} s ({serial / throughput / 60:.1f} min) of training before any framework cost")


if __name__ == "__main__":
    main()
