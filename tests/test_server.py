"""A real MLflow tracking server (as `make server` starts it) and a Ray multirun (hydra/launcher=ray) logging into it.

The multirun runs in a subprocess, as a user runs it: Ray's workers are processes of their own, and Hydra's
in-process state (GlobalHydra, HydraConfig) is best left out of it. Marked `server` (and `data`, through
akit_root): `pytest -m server` runs these tests, `-m "not server"` leaves them out. 75-115 s on 2 busy cores:
the server's start (7-30 s), a 4-job multirun (45-65 s) and a failing 1-job multirun (20-35 s).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from conftest import quick_drift
from mlflow.entities import LoggedModelStatus, RunStatus
from mlflow.tracking import MlflowClient

pytestmark = [pytest.mark.server, pytest.mark.slow]

SEEDS = [0, 1, 2, 3]
EXPERIMENT = "dvl-deeponet"  # conf/logger/mlflow.yaml
SERVER_START_S = 120.0  # bound on the wait for /health: 5 s on an idle machine, 30 s when its 2 cores are busy
MULTIRUN_S = 480.0  # bound on one multirun (about 50 s here); past it the test fails with the output so far
STOP_S = 20.0


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def stop(proc: subprocess.Popen) -> None:
    """End a process started in a session of its own, and every process of that session (its group)."""
    if proc.poll() is not None:
        return
    for sig, wait_s in ((signal.SIGTERM, STOP_S), (signal.SIGKILL, STOP_S)):
        try:
            os.killpg(proc.pid, sig)  # the group is this one process's: start_new_session=True
        except ProcessLookupError:
            return
        try:
            proc.wait(wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def healthy(uri: str) -> bool:
    try:
        with urllib.request.urlopen(f"{uri}/health", timeout=2) as answer:
            return answer.status == 200
    except (urllib.error.URLError, OSError):
        return False


@pytest.fixture(scope="module")
def tracking_server(tmp_path_factory):
    """`mlflow server` on a free local port: SQLite store and served artifacts in a temporary folder.

    Yields (uri, artifact folder); the server is stopped when the module's tests are done, whatever happened.
    """
    folder = tmp_path_factory.mktemp("mlflow-server")
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    artifacts = folder / "mlartifacts"
    env = os.environ | {"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}  # as in `make server`
    command = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", f"sqlite:///{folder}/mlflow.db",
               "--serve-artifacts", "--artifacts-destination", str(artifacts),
               "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    with open(folder / "server.log", "w") as log:
        proc = subprocess.Popen(command, cwd=folder, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            deadline = time.monotonic() + SERVER_START_S
            while not healthy(uri):
                if proc.poll() is not None or time.monotonic() > deadline:
                    why = f"exited with {proc.returncode}" if proc.poll() is not None else \
                        f"no /health answer in {SERVER_START_S:.0f} s"
                    pytest.fail(f"mlflow server {why}:\n{tail(folder / 'server.log')}", pytrace=False)
                time.sleep(0.5)
            yield uri, artifacts
        finally:
            stop(proc)


def tail(path: Path, lines: int = 60) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])


def ray_multirun(tmp_path: Path, akit_root: Path, parse_cache: Path, uri: str, *overrides: str):
    """`python -m dvl_deeponet.run -m hydra/launcher=ray ...` (1 epoch) into the server; (exit code, output)."""
    command = [sys.executable, "-m", "dvl_deeponet.run", "-m", "hydra/launcher=ray",
               f"data.root={akit_root}", f"data.cache_dir={parse_cache}", f"logger.mlflow.tracking_uri={uri}",
               f"hydra.sweep.dir={tmp_path}/multirun", "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
               *quick_drift(1), *overrides]
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "RAY_ADDRESS")}
    env |= {"RAY_DEDUP_LOGS": "0", "RAY_USAGE_STATS_ENABLED": "0", "HYDRA_FULL_ERROR": "1"}
    output = tmp_path / "multirun.log"
    with open(output, "w") as log:
        proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            code = proc.wait(MULTIRUN_S)
        except subprocess.TimeoutExpired:
            stop(proc)  # Ray's processes go with it (its reaper ends them when the driver dies)
            pytest.fail(f"the multirun did not end in {MULTIRUN_S:.0f} s:\n{tail(output)}", pytrace=False)
        finally:
            stop(proc)
    return code, output.read_text(errors="replace")


def test_ray_multirun_logs_every_job_into_the_server(tracking_server, tmp_path, akit_root, parse_cache):
    uri, artifact_folder = tracking_server
    start = time.perf_counter()
    code, output = ray_multirun(tmp_path, akit_root, parse_cache, uri, f"seed={','.join(map(str, SEEDS))}")
    took = time.perf_counter() - start
    assert code == 0, f"exit code {code} after {took:.0f} s:\n{output[-6000:]}"

    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name(EXPERIMENT)
    assert experiment is not None, f"no experiment {EXPERIMENT} on the server"
    found = client.search_runs([experiment.experiment_id])
    # The jobs' runs: a sweep's parent run (tag role=sweep, when multiruns have one) is no job.
    parents = [r for r in found if r.data.tags.get("role") == "sweep"]
    jobs = [r for r in found if "seed" in r.data.tags and r.data.tags.get("role") != "sweep"]
    assert sorted(int(r.data.tags["seed"]) for r in jobs) == SEEDS, [r.info.run_name for r in found]
    assert len({r.data.tags["sweep_id"] for r in jobs}) == 1 and jobs[0].data.tags["sweep_id"]
    if parents:  # one parent for the one multirun, and every job its child: Ray workers found it in the store
        assert len(parents) == 1
        assert {r.data.tags.get("mlflow.parentRunId") for r in jobs} == {parents[0].info.run_id}

    for run in jobs:
        run_id, name = run.info.run_id, run.info.run_name
        assert run.info.status == RunStatus.to_string(RunStatus.FINISHED), name
        assert {"test/vrmse", "val/vrmse", "val/vrmse_best"} <= set(run.data.metrics), name
        assert len(client.get_metric_history(run_id, "train/loss")) == 1, name  # one epoch, one value

        # Artifacts went through the server (mlflow-artifacts:) into its folder, not into a local ./mlruns.
        assert run.info.artifact_uri.startswith("mlflow-artifacts:"), run.info.artifact_uri
        artifacts = {a.path for a in client.list_artifacts(run_id)}
        assert {"config.yaml", "test_predictions.csv", "test_trajectories.json", "checkpoints"} <= artifacts, (name,
                                                                                                   artifacts)
        checkpoints = client.list_artifacts(run_id, "checkpoints")
        assert any(a.path.endswith(".ckpt") and a.file_size for a in checkpoints), (name, checkpoints)
        assert list(artifact_folder.rglob(f"{run_id}/artifacts/config.yaml")), f"{name}: not in {artifact_folder}"
        (tmp_path / run_id).mkdir()
        config = Path(client.download_artifacts(run_id, "config.yaml", str(tmp_path / run_id))).read_text()
        assert f"\nseed: {run.data.tags['seed']}\n" in f"\n{config}", name  # and they come back through it

        # The run's estimator as an MLflow 3 model, named after the run, with this run as its source.
        logged = client.search_logged_models([experiment.experiment_id], filter_string=f"source_run_id = '{run_id}'")
        models = [m for m in logged if m.name == run.info.run_name]
        assert len(models) == 1, f"{name}: logged models {[m.name for m in logged]}, expected one named as its run"
        [model] = models
        assert model.status == LoggedModelStatus.READY, (name, model.status)
        assert "MLmodel" in {a.path for a in client.list_logged_model_artifacts(model.model_id)}, name
        outputs = client.get_run(run_id).outputs
        assert model.model_id in {o.model_id for o in (outputs.model_outputs if outputs else [])}, name

        # The job's own output came through Ray to the console of the multirun.
        assert run_id in output, f"{name}: its output (MLflow run {run_id}) is not in the multirun's output"
    assert "(_run_job pid=" in output


def test_failing_job_fails_the_ray_multirun_once(tracking_server, tmp_path, akit_root, parse_cache):
    uri, _ = tracking_server
    code, output = ray_multirun(tmp_path, akit_root, parse_cache, uri, "seed=-1",
                                "logger.mlflow.experiment_name=failing")
    assert code != 0, output[-6000:]
    assert "seed=-1: expected a whole number" in output, output[-6000:]  # the job's error reaches the console
    assert "retries remaining" not in output, output[-6000:]  # max_retries: 0, the job is not started again
