"""Runs as a scheduler sees them: real `python -m dvl_deeponet.run` processes, started together, signalled, killed.

Each test starts its processes in a session of their own (start_new_session), as a batch system does, and
reads what they left: exit status, MLflow store, output folders and checkpoints.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import quick_drift
from helpers import only_run, runs_in
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

START_S = 120.0  # bound on the wait for a process to reach a point (its start alone takes 5-10 s here)


@pytest.fixture
def start(akit_root, parse_cache, tmp_path):
    """Start `python -m dvl_deeponet.run OVERRIDES` in tmp_path, logging into tmp_path/mlflow.db; its Popen,
    with its console output in tmp_path/<name>.log. What a failed test leaves running is killed."""
    started = []

    def _start(name: str, *overrides: str) -> subprocess.Popen:
        command = [sys.executable, "-m", "dvl_deeponet.run", *[o for o in overrides if o.startswith("-")],
                   f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                   f"logger.mlflow.tracking_uri={store(tmp_path)}",
                   "trainer.enable_progress_bar=false", *quick_drift(1),
                   *[o for o in overrides if not o.startswith("-")]]
        with open(tmp_path / f"{name}.log", "w") as log:
            proc = subprocess.Popen(command, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        proc.name, proc.log = name, tmp_path / f"{name}.log"
        started.append(proc)
        return proc

    yield _start
    for proc in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # its session: the process and its workers
            proc.wait()


def store(folder: Path) -> str:
    return f"sqlite:///{folder}/mlflow.db"


def finish(proc: subprocess.Popen, timeout: float = 300.0) -> int:
    """The exit status of proc (128+signal as a shell shows a process a signal ended)."""
    try:
        code = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"{proc.name} did not end in {timeout} s:\n{proc.log.read_text()[-3000:]}")
    return 128 - code if code < 0 else code


def wait_for_epoch(proc: subprocess.Popen, checkpoint: Path, epoch: int) -> None:
    """Wait until `checkpoint` holds `epoch` (or a later one): Lightning writes it whole (a rename)."""
    deadline = time.monotonic() + START_S
    while saved_epoch(checkpoint) < epoch:
        if proc.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"{proc.name} saved no epoch {epoch} (status {proc.poll()}):\n{proc.log.read_text()[-3000:]}")
        time.sleep(0.05)


def saved_epoch(checkpoint: Path) -> int:
    return torch.load(checkpoint, weights_only=False)["epoch"] if checkpoint.is_file() else -1


def steps(uri: str, run, key: str) -> list[int]:
    return sorted(m.step for m in MlflowClient(uri).get_metric_history(run.info.run_id, key))


def assert_clean_log(proc: subprocess.Popen) -> None:
    text = proc.log.read_text()
    for trouble in ("database is locked", "Failed to log run data", "OperationalError", "Traceback"):
        assert trouble not in text, f"{proc.name}: {trouble}\n{text[-3000:]}"


# 1. A new SQLite store, taken by several processes at once, with the same overrides in the same second


def test_processes_started_together_share_a_new_store_and_keep_their_own_folders(start, tmp_path):
    procs = [start(f"twin{i}", "trainer.max_epochs=1") for i in range(3)]  # a shell loop's `&`, array jobs
    assert [finish(p) for p in procs] == [0, 0, 0]
    for proc in procs:
        assert_clean_log(proc)
    uri = store(tmp_path)
    by_pid = {r.data.tags["pid"]: r for r in runs_in(uri)}
    assert sorted(by_pid) == sorted(str(p.pid) for p in procs)
    assert {r.info.status for r in by_pid.values()} == {"FINISHED"}
    assert all(steps(uri, r, "val/vrmse") == [0] and "test/vrmse" in r.data.metrics for r in by_pid.values())
    folders = sorted((tmp_path / "outputs").glob("*/*"))
    assert len(folders) == 3  # not one folder shared: its config of one run, its last.ckpt of another
    for folder in folders:
        run = by_pid[folder.name.rsplit("-pid", 1)[1]]  # the folder of the process that ran it
        assert OmegaConf.load(folder / ".hydra" / "hydra.yaml").hydra.runtime.output_dir == str(folder)
        assert OmegaConf.load(folder / ".hydra" / "config.yaml").trainer.max_epochs == 1
        assert (folder / "checkpoints" / "last.ckpt").is_file() and list(folder.glob("checkpoints/best-*.ckpt"))
        assert f"MLflow run {run.info.run_id} " in (folder / "run.log").read_text()
    client = MlflowClient(uri)  # the store still takes new experiments, runs and metrics
    run = client.create_run(client.create_experiment("after"))
    client.log_metric(run.info.run_id, "x", 1.0)
    client.set_terminated(run.info.run_id)
    assert client.get_run(run.info.run_id).data.metrics == {"x": 1.0}


# 2. kill -9: the metrics up to the last moments are kept, and the next run marks the dead one KILLED


def test_killed_run_keeps_its_metrics_and_the_next_run_marks_it(start, tmp_path):
    proc = start("killed", "trainer.max_epochs=500", f"hydra.run.dir={tmp_path}/killed")
    last = tmp_path / "killed" / "checkpoints" / "last.ckpt"
    wait_for_epoch(proc, last, 9)  # its first write (every 10 epochs)
    time.sleep(1.0)  # a moment into later epochs: what was logged then must be stored too
    killed_at_ms = time.time() * 1000
    proc.send_signal(signal.SIGKILL)
    assert finish(proc) == 128 + signal.SIGKILL
    uri = store(tmp_path)
    dead = only_run(uri)
    assert dead.info.status == "RUNNING"  # nothing could end it
    assert {"host", "pid", "pid_start"} <= dead.data.tags.keys() and dead.data.tags["pid"] == str(proc.pid)
    epoch = saved_epoch(last)
    # a checkpoint of epoch k: every metric of the epochs before k was in the store before it was written
    for key in ("val/vrmse", "val/loss", "val/vrmse_best", "val/best_epoch", "train/loss", "train/loss_vel"):
        assert steps(uri, dead, key)[:epoch] == list(range(epoch)), key
    # and the later ones within milliseconds: the newest stored is from the last moments before the kill
    newest = max(m.timestamp for m in MlflowClient(uri).get_metric_history(dead.info.run_id, "val/vrmse"))
    assert killed_at_ms - newest < 3000, "more than the last few seconds of metrics were lost"

    assert finish(start("next", "model=ls", f"hydra.run.dir={tmp_path}/next")) == 0
    dead_now, following = runs_in(uri)
    assert dead_now.info.status == "KILLED" and following.info.status == "FINISHED"
    assert f"its process {proc.pid} on " in dead_now.data.tags["killed_reason"]


# 3. SIGTERM (a time limit) and SIGINT (Ctrl+C): exit 128+signal, the run KILLED, resumable


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_stop_signal_ends_the_run_killed_and_it_resumes(start, tmp_path, signum):
    proc = start("stopped", "trainer.max_epochs=500", f"hydra.run.dir={tmp_path}/part")
    last = tmp_path / "part" / "checkpoints" / "last.ckpt"
    wait_for_epoch(proc, last, 9)  # its first write (every 10 epochs)
    wait_for_logged(proc, tmp_path / "mlflow.db", 11)  # epochs on: the stop writes the last of them
    proc.send_signal(signum)
    assert finish(proc) == 128 + signum
    uri = store(tmp_path)
    stopped = only_run(uri)
    assert stopped.info.status == "KILLED"
    assert stopped.data.tags["killed_reason"] == signal.Signals(signum).name
    epoch = saved_epoch(last)  # the last whole epoch: Lightning stops at the end of a batch, saves no part epoch
    assert epoch > 9  # written by the stop, not the last 10th epoch's
    assert steps(uri, stopped, "val/vrmse") == list(range(epoch + 1))  # every epoch it finished, flushed
    assert steps(uri, stopped, "train/loss") == list(range(epoch + 1))
    if signum == signal.SIGINT:
        return  # the same path as SIGTERM from here on: resumed once, below, for both

    resumed = start("resumed", f"ckpt_path={last}", f"trainer.max_epochs={epoch + 3}", f"hydra.run.dir={tmp_path}/res")
    assert finish(resumed) == 0
    _, again = runs_in(uri)
    assert again.info.status == "FINISHED" and again.data.tags["resumed_from"] == str(last)
    assert steps(uri, again, "val/vrmse") == [epoch + 1, epoch + 2]
    assert saved_epoch(last) == epoch + 2


def test_stop_signal_outside_training_ends_the_run_killed(start, tmp_path):
    """A SIGTERM while the run logs its artifacts and model (after every trainer stage) stops it at once."""
    proc = start("stopped", "trainer.max_epochs=1", f"hydra.run.dir={tmp_path}/out")
    deadline = time.monotonic() + START_S
    while not list(tmp_path.glob("mlruns/*/*/artifacts/test_predictions.csv")):  # the first artifact logged
        assert proc.poll() is None and time.monotonic() < deadline, proc.log.read_text()[-3000:]
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    assert finish(proc) == 128 + signal.SIGTERM
    run = only_run(store(tmp_path))
    assert run.info.status == "KILLED" and run.data.tags["killed_reason"] == "SIGTERM"


def logged(database: Path, key: str) -> int:
    """How many runs of the store have metric `key`. Read with sqlite3: quick to poll, and unlike an MlflowClient
    it never creates the store's tables itself while the runs do."""
    if not database.is_file():
        return 0
    with sqlite3.connect(database, timeout=5) as con:
        try:
            return con.execute("SELECT COUNT(DISTINCT run_uuid) FROM metrics WHERE key = ?", (key,)).fetchone()[0]
        except sqlite3.OperationalError:  # no tables yet
            return 0


def logged_epoch(database: Path, key: str = "val/vrmse") -> int:
    """The latest epoch with metric `key` in the store (-1: none yet), read with sqlite3 as `logged` reads it."""
    if not database.is_file():
        return -1
    with sqlite3.connect(database, timeout=5) as con:
        try:
            [latest] = con.execute("SELECT MAX(step) FROM metrics WHERE key = ?", (key,)).fetchone()
        except sqlite3.OperationalError:  # no tables yet
            return -1
    return -1 if latest is None else latest


def wait_for_logged(proc: subprocess.Popen, database: Path, epoch: int) -> None:
    """Wait until the store holds the validation of `epoch` (or a later one)."""
    deadline = time.monotonic() + START_S
    while logged_epoch(database) < epoch:
        if proc.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"{proc.name} logged no epoch {epoch} (status {proc.poll()}):\n{proc.log.read_text()[-3000:]}")
        time.sleep(0.05)


# 3b. A multirun (joblib launcher) stopped by SIGTERM: non-zero, no run FINISHED or left RUNNING


def test_stopped_multirun_exits_non_zero_and_ends_its_runs_killed(start, tmp_path):
    """SLURM at a time limit, or Ctrl+C, signal every process of the job."""
    proc = start("sweep", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "seed=0,1",
                 "trainer.max_epochs=500")
    deadline = time.monotonic() + START_S
    while logged(tmp_path / "mlflow.db", "val/vrmse") < 2:  # both jobs are training
        assert proc.poll() is None and time.monotonic() < deadline, proc.log.read_text()[-3000:]
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGTERM)
    assert finish(proc) == 128 + signal.SIGTERM
    found = runs_in(store(tmp_path))
    [parent] = [r for r in found if r.data.tags.get("role") == "sweep"]
    assert parent.info.status == "KILLED"
    assert {r.info.status for r in found} == {"KILLED"}
    # the jobs found the parent by the sweep folder, named with the launcher's pid: two sweeps never share it
    sweep = parent.data.tags["sweep_id"]  # relative to the launching folder
    assert sweep.endswith(f"-pid{proc.pid}") and (tmp_path / sweep / "multirun.yaml").is_file()
    assert all(r.data.tags["mlflow.parentRunId"] == parent.info.run_id for r in found if r is not parent)
