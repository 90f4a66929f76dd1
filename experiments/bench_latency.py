"""Latency of one DVL epoch on one CPU thread: in-framework StreamingEstimator, TorchScript, ONNX Runtime.

    python experiments/bench_latency.py [--run-id ID --tracking-uri URI] [--steps 2000] [--warmup 200]
                                        [--epochs 3] [OVERRIDES ...]

Without --run-id it first trains a short run (`--epochs`, default DeepONet-I on S1, OVERRIDES passed to
dvl_deeponet.run; data from $DVL_DEEPONET_DATA, else ../shared/akit beside the repository) into a
temporary MLflow store. It then replays a test trajectory of the run one epoch at
a time (the beams and IMU samples a vehicle would hand over) and times, per epoch, what the vehicle
would call:

    framework    StreamingEstimator.step(t, beams, imu): window update, normalization, eager PyTorch
    torchscript  StreamingEstimator.push(...) + the exported model.pt
    onnxruntime  StreamingEstimator.push(...) + the exported model.onnx in ONNX Runtime (1 thread)

and prints p50 / p99 / max wall time and p50 / p99 thread CPU time in microseconds over `--steps` epochs
after `--warmup` untimed ones. Target: p99 under 1 ms for DeepONet. On a loaded machine the wall-clock p99
includes preemption by other processes; the CPU time is the cost of the step itself.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

torch.set_num_threads(1)  # before any torch work: the vehicle budget is one core
try:
    torch.set_num_interop_threads(1)
except RuntimeError:  # already set by an earlier parallel call in this process
    pass

from dvl_deeponet.data.akit import default_root, load_trajectory  # noqa: E402
from dvl_deeponet.inference import TrainedEstimator  # noqa: E402
from dvl_deeponet.inference.export import as_tensors, export, onnx_session, run_onnx  # noqa: E402

# The data beside the repository, as the tests read it, unless $DVL_DEEPONET_DATA says otherwise.
SHARED_AKIT = Path(__file__).resolve().parents[2] / "shared" / "akit"


def train_short_run(tmp: Path, epochs: int, overrides: list[str]) -> tuple[str, str]:
    """A short dvl_deeponet.run into a temporary store; returns (run id, tracking uri)."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp}/mlflow.db"
    if not os.environ.get("DVL_DEEPONET_DATA") and SHARED_AKIT.is_dir():
        overrides = [f"data.root={SHARED_AKIT}", *overrides]
    subprocess.run([sys.executable, "-m", "dvl_deeponet.run", f"trainer.max_epochs={epochs}",
                    "trainer.enable_progress_bar=false", f"logger.mlflow.tracking_uri={uri}",
                    f"hydra.run.dir={tmp}/run", *overrides], check=True, stdout=subprocess.DEVNULL)
    client = MlflowClient(uri)
    [run] = client.search_runs([e.experiment_id for e in client.search_experiments()])
    return run.info.run_id, uri


def timed(call, feed, steps: int, warmup: int, reset) -> tuple[np.ndarray, np.ndarray]:
    """Per-call wall and thread-CPU time (us) of call(*epoch) over the replayed feed, reset at each wrap.

    Both are kept: on a loaded machine the wall-clock tail is the scheduler preempting the process
    (a time slice is a few ms), which the thread's CPU time does not count.
    """
    wall, cpu = np.empty(steps), np.empty(steps)
    for i in range(warmup + steps):
        j = i % len(feed)
        if j == 0:
            reset()  # a new pass over the trajectory starts a new stream (time goes back to t_0)
        start, start_cpu = time.perf_counter_ns(), time.thread_time_ns()
        call(*feed[j])
        elapsed_cpu, elapsed = time.thread_time_ns() - start_cpu, time.perf_counter_ns() - start
        if i >= warmup:
            wall[i - warmup], cpu[i - warmup] = elapsed / 1e3, elapsed_cpu / 1e3
    return wall, cpu


def main() -> None:
    """Train (or take) a run, export it, time the three backends on a replayed test trajectory."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-id")
    parser.add_argument("--tracking-uri")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    with tempfile.TemporaryDirectory() as tmp:
        run_id, uri = args.run_id, args.tracking_uri
        if run_id is None:
            run_id, uri = train_short_run(Path(tmp), args.epochs, args.overrides)
        trained = TrainedEstimator.from_run(run_id, uri)
        paths = export(trained, Path(tmp) / "exported")
        scripted = torch.jit.load(str(paths["torchscript"]))
        session = onnx_session(paths["onnx"])
        root = trained.config.data.root or default_root()
        traj = load_trajectory(root, int(trained.config.split.test[0]), trained.config.data.get("cache_dir"))
        feed = list(trained.replay(traj))
        stream = trained.stream()

        def torchscript_step(t, beams, imu):
            x = stream.push(t, beams, imu)
            with torch.inference_mode():
                return scripted(*as_tensors(x))

        def onnx_step(t, beams, imu):
            return run_onnx(session, stream.push(t, beams, imu))

        results = {name: timed(call, feed, args.steps, args.warmup, stream.reset)
                   for name, call in (("framework", stream.step), ("torchscript", torchscript_step),
                                      ("onnxruntime", onnx_step))}
    print(f"\n{trained.name} (run {run_id}), W={trained.window}: one epoch per call, 1 thread, "
          f"{args.steps} epochs after {args.warmup} warm-up (trajectory {traj.id})")
    print(f"{'backend':12s} {'p50 us':>9s} {'p99 us':>9s} {'max us':>9s}   {'cpu p50':>9s} {'cpu p99':>9s}")
    for name, (wall, cpu) in results.items():
        p50, p99 = np.percentile(wall, [50, 99])
        c50, c99 = np.percentile(cpu, [50, 99])
        print(f"{name:12s} {p50:9.1f} {p99:9.1f} {wall.max():9.1f}   {c50:9.1f} {c99:9.1f}")
    worst = max(np.percentile(wall, 99) for wall, _ in results.values())
    worst_cpu = max(np.percentile(cpu, 99) for _, cpu in results.values())
    print(f"target p99 < 1000 us: wall {'met' if worst < 1000 else 'NOT met'} (worst {worst:.1f} us), "
          f"thread CPU {'met' if worst_cpu < 1000 else 'NOT met'} (worst {worst_cpu:.1f} us); "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

if __name__ == "__main__":
    main()
