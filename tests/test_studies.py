"""The paper's studies as Hydra multiruns: configs compose and expand, sweeps land in MLflow, in parallel too."""

from __future__ import annotations

import pandas as pd
import pytest
from helpers import runs_in
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from mlflow.artifacts import download_artifacts
from mlflow.tracking import MlflowClient

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

STUDIES = {  # study: (jobs for 3 seeds, variant, models)
    "noise_resilient": (15, "I", {"ls", "kf", "cnn", "beamsnet_v1", "deeponet"}),
    "dvl_only": (15, "II", {"ls", "kf", "cnn", "beamsnet_v2", "deeponet"}),
    "beam_recovery": (15, "III", {"elc", "elc_last_velocity", "kf", "missbeamnet", "deeponet"}),
    "window_ablation": (30, "I", {"deeponet"}),
    "cross_validation": (36, "I", {"ls", "kf", "beamsnet_v1", "deeponet"}),
    "beyond": (378, "I", {"ls", "ls_calibrated", "kf", "ins", "deeponet", "deeponet_gate", "deeponet_beam_gate",
                          "deeponet_ls", "deeponet_kf", "deeponet_kf_aug", "cnn_kf_aug", "cnn_kf_aug_gate",
                          "cnn_kf_aug_beam_gate", "cnn_kf_aug_anchored"}),
}


def sweep_jobs(cfg) -> list[list[str]]:
    overrides = [f"{key}={value}" for key, value in cfg.hydra.sweeper.params.items()]
    [jobs] = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(overrides), None)
    return jobs


@pytest.mark.parametrize("study", list(STUDIES))
def test_study_config_composes_and_expands(compose_cfg, study):
    n_jobs, variant, models = STUDIES[study]
    cfg = compose_cfg(f"experiment={study}", "seeds=3", "members=1")  # one job per seed
    assert cfg.study == study and cfg.variant.name == variant
    jobs = sweep_jobs(cfg)
    assert len(jobs) == n_jobs
    swept_models = {o.split("=")[1] for job in jobs for o in job if o.startswith("model=")} or {cfg.model.name}
    assert swept_models == models
    assert {o for job in jobs for o in job if o.startswith("seed=")} == {"seed=0", "seed=1", "seed=2"}
    # By default a job trains a block of members=seeds seeds (train.seed_block): one job per setting.
    assert {o for job in sweep_jobs(compose_cfg(f"experiment={study}")) for o in job if "seed" in o} == {"seed=0"}
    assert len(sweep_jobs(compose_cfg(f"experiment={study}", "seeds=5", "members=2"))) == n_jobs // 3 * 3


def test_window_ablation_sweeps_windows(compose_cfg):
    windows = {o for job in sweep_jobs(compose_cfg("experiment=window_ablation")) for o in job if "window" in o}
    assert windows == {f"data.window={w}" for w in range(2, 21, 2)}


def test_tiny_multirun_lands_in_mlflow(run_cli, capsys):
    code, uri = run_cli("-m", "experiment=noise_resilient", "seeds=2", "hydra.sweeper.params.model='ls,deeponet'",
                        epochs=1)
    assert code == 0
    client, found = MlflowClient(uri), runs_in(uri, jobs_only=True)
    # One parent run per sweep, FINISHED, with the jobs as its children and their table as an artifact.
    [parent] = client.search_runs([found[0].info.experiment_id], "tags.role = 'sweep'")
    assert parent.info.status == "FINISHED" and parent.data.tags["study"] == "noise_resilient"
    assert {r.data.tags["mlflow.parentRunId"] for r in found} == {parent.info.run_id}
    assert parent.data.metrics["val/vrmse_best"] == min(r.data.metrics["val/vrmse_best"] for r in found)
    jobs = pd.read_csv(download_artifacts(run_id=parent.info.run_id, artifact_path="jobs.csv", tracking_uri=uri))
    assert sorted(jobs["run"]) == sorted(r.info.run_name for r in found) and set(jobs["status"]) == {"FINISHED"}
    assert "Jobs of this multirun" in capsys.readouterr().out
    # A job's time is its run's duration in MLflow, which starts when the job does (not when its logging does), and
    # time/run_s is the same span; the two seeds trained as one model started together, with their job.
    duration = {r.info.run_name: (r.info.end_time - r.info.start_time) / 1000 for r in found}
    assert all(abs(row.time_s - duration[row.run]) < 1.0 for row in jobs.itertuples())
    assert all(abs(r.data.metrics["time/run_s"] - duration[r.info.run_name]) < 1.0 for r in found)
    first, second = sorted((r for r in found if "deeponet" in r.info.run_name), key=lambda r: r.info.run_name)
    assert abs(first.info.start_time - second.info.start_time) < 1000 < second.info.end_time - first.info.start_time
    # LS is model-based: one run for the study; DeepONet one per seed.
    assert sorted(r.info.run_name for r in found) == ["I-deeponet-S1-W2-s0-max_epochs=1-drift_draws=1",
                                                      "I-deeponet-S1-W2-s1-max_epochs=1-drift_draws=1",
                                                      "I-ls-S1-W2-s0-drift_draws=1"]
    assert {r.data.tags["study"] for r in found} == {"noise_resilient"}
    assert len({r.data.tags["sweep_id"] for r in found}) == 1 and found[0].data.tags["sweep_id"]
    assert all(r.info.status == "FINISHED" and "test/vrmse" in r.data.metrics for r in found)


@pytest.mark.parametrize(("launcher", "n"), [("joblib", 4), ("submitit_local", 2)])
def test_parallel_runs_into_one_store_lose_nothing(run_cli, launcher, n):
    extra = ["hydra.launcher.n_jobs=4"] if launcher == "joblib" else []
    code, uri = run_cli("-m", f"hydra/launcher={launcher}", *extra, f"seed={','.join(map(str, range(n)))}",
                        epochs=1)
    assert code == 0
    client, found = MlflowClient(uri), runs_in(uri, jobs_only=True)
    assert sorted(r.data.tags["seed"] for r in found) == [str(i) for i in range(n)]
    for run in found:
        assert run.info.status == "FINISHED"
        assert {"test/vrmse", "val/vrmse"} <= set(run.data.metrics)
        assert len(client.get_metric_history(run.info.run_id, "train/loss")) == 1
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"config.yaml", "test_predictions.csv", "test_trajectories.json", "figures", "checkpoints"} <= artifacts


def test_a_sweep_creates_a_new_store_only_under_its_lock(tmp_path, monkeypatch):
    """An MlflowClient creates a missing SQLite store at once: a sweep must not make one before prepare_store
    (under the store's lock), or two sweeps starting on one new store race (make reproduce runs two at once)."""
    import mlflow.tracking
    from omegaconf import OmegaConf

    from dvl_deeponet.tracking import store
    from dvl_deeponet.tracking import sweep as tracking

    db, inside, made = tmp_path / "mlflow.db", [False], []
    client, prepare = mlflow.tracking.MlflowClient, store.prepare_store

    def recording_client(uri):
        made.append(db.exists() or inside[0])  # the store exists already, or prepare_store is making it
        return client(uri)

    def locked_prepare(uri, name, tags=None):
        inside[0] = True
        try:
            return prepare(uri, name, tags)
        finally:
            inside[0] = False

    # what the sweep's callback imports when a multirun starts (a single run imports neither for it)
    monkeypatch.setattr(mlflow.tracking, "MlflowClient", recording_client)
    monkeypatch.setattr(store, "prepare_store", locked_prepare)
    config = OmegaConf.create({"logger": {"mlflow": {"tracking_uri": f"sqlite:///{db}", "experiment_name": "x"}},
                               "study": "noise_resilient", "hydra": {"sweep": {"dir": str(tmp_path / "sweep")}}})
    sweep = tracking.SweepRun()
    sweep.on_multirun_start(config)
    sweep.end("FINISHED")
    assert made and all(made)
