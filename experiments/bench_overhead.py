"""Framework overhead: one DeepONet-I run (S1) through dvl_deeponet.run against a plain PyTorch loop.

    python experiments/bench_overhead.py [--epochs 100] [--repeat 1] [OVERRIDES ...]

Both train the same model on the same tensors in this process, validate every epoch and keep the best
epoch, then test once; the framework run also does everything a user gets (Lightning, MLflow params,
per-epoch metrics, checkpoint, artifacts). Prints both wall times and their ratio.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import lightning as L
import torch
from dvl_deeponet.conf import CONFIG_MODULE
from hydra import compose, initialize_config_module
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import open_dict

from dvl_deeponet.build import build
from dvl_deeponet.metrics import VRMSE
from dvl_deeponet.module import physics_loss, velocity_loss
from dvl_deeponet.run import train_and_test
from dvl_deeponet.tracking import prepare_store


def plain_loop(cfg) -> float:
    """The same training as the framework's, hand-written: AdamW, eq. 34 loss, best validation epoch, test."""
    torch.set_num_threads(cfg.threads)
    L.seed_everything(cfg.seed, verbose=False)
    datamodule, module = build(cfg)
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
    net.load_state_dict(best_state)
    with torch.no_grad():
        metric = VRMSE()
        metric.update(net(test), test["v"])
        return metric.compute().item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--repeat", type=int, default=1)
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
        plain_loop(cfg)  # warm-up: the data cache, torch kernels, imports
        # a store is created once, not per run: not part of a run's cost
        prepare_store(cfg.logger.mlflow.tracking_uri, cfg.logger.mlflow.experiment_name)
        times = {"plain": [], "framework": []}
        for _ in range(args.repeat):
            start = time.perf_counter()
            plain = plain_loop(cfg)
            times["plain"].append(time.perf_counter() - start)
            start = time.perf_counter()
            framework = train_and_test(cfg)["test/vrmse"]
            times["framework"].append(time.perf_counter() - start)
    span = {k: f"{min(v):.2f}-{max(v):.2f} s" if len(v) > 1 else f"{v[0]:.2f} s" for k, v in times.items()}
    ratios = [f / p for f, p in zip(times["framework"], times["plain"], strict=True)]
    print(f"\nplain PyTorch loop: {span['plain']} (test VRMSE {plain:.4f})")
    print(f"framework run:      {span['framework']} (test VRMSE {framework:.4f})")
    print(f"ratio framework / plain, per repeat: {min(ratios):.2f}-{max(ratios):.2f}")


if __name__ == "__main__":
    main()
