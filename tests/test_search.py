"""hparams_search=deeponet_optuna: trials tagged in MLflow, a study file that resumes, and no view of the test set."""

from __future__ import annotations

import math

import numpy as np
import optuna
import pandas as pd
import pytest
from helpers import runs_in
from hydra.core.utils import JobReturn, JobStatus
from omegaconf import OmegaConf
from optuna.distributions import CategoricalDistribution, LogUniformDistribution, UniformDistribution
from optuna.trial import TrialState

from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.layout import COLUMNS, csv_path
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.training.search import FailNonFinite, JsonStorage, ResumableTPESampler

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

# A tiny search: 1-epoch trainings of a narrow network; lr, lambda_ls and W searched, the rest fixed.
TINY = ("-m", "hparams_search=deeponet_optuna", "model.estimator.branch_channels=[8,8,8]",
        "model.estimator.trunk_hidden=[8,8]", "model.estimator.p=8", "model.optimizer.weight_decay=0.01",
        "data.window=int(interval(2,4))")
SEARCHED = {"model.optimizer.lr", "model.loss.lambda_ls", "data.window"}


@pytest.fixture
def search_cfg(compose_cfg):
    return compose_cfg("hparams_search=deeponet_optuna")


def study_trials(path, name) -> list[optuna.trial.FrozenTrial]:
    """The trials of study `name` in the study file `path`, as a new process would load them."""
    return optuna.load_study(study_name=name, storage=JsonStorage(path)).trials


def results(sweep_dir) -> dict:
    return OmegaConf.to_container(OmegaConf.load(sweep_dir / "optimization_results.yaml"))


def test_search_logs_every_trial_and_the_best(run_cli, search_cfg, tmp_path):
    code, uri = run_cli(*TINY, "hydra.sweeper.n_trials=3", epochs=1)
    assert code == 0
    # The default study file: multirun/optuna/<search>.json in the launching directory (run_cli's tmp_path).
    trials = study_trials(tmp_path / "multirun" / "optuna" / f"{search_cfg.search}.json", search_cfg.search)
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 3
    runs = runs_in(uri, f"tags.search = '{search_cfg.search}'", jobs_only=True)
    assert len(runs) == 3 and {r.info.status for r in runs} == {"FINISHED"}
    assert len({r.info.run_name for r in runs}) == 3
    # What the sweeper got is each run's val/vrmse_best, in trial order; never a test score.
    assert [r.data.metrics["val/vrmse_best"] for r in runs] == pytest.approx([t.value for t in trials], rel=1e-6)
    best = min(trials, key=lambda t: t.value)
    found = results(tmp_path / "multirun")
    assert set(found["best_params"]) == SEARCHED
    assert found["best_params"] == best.params
    assert found["best_value"] == pytest.approx(best.value)


def altered_copy(src, dst, test_ids) -> None:
    """dst: the A-KIT folders of src (symlinks), the test trajectories' DVL velocities scaled by 1.5.

    The loader takes any well-formed file; the git blob id (manifest) only decides whether the GT file
    gets the original release's header/pitch fix. The GT files stay the original ones (an altered GT
    file would be an unknown blob, read without that fix); DVL velocities are both the beams' source
    and the target, so the test inputs and targets change.
    """
    dst.mkdir()
    for folder in sorted(src.glob("Trajectory*")):
        traj = int(folder.name.removeprefix("Trajectory"))
        if traj not in test_ids:
            (dst / folder.name).symlink_to(folder, target_is_directory=True)
            continue
        (dst / folder.name).mkdir()
        for sensor in ("IMU", "GT"):
            csv_path(dst, traj, sensor).symlink_to(csv_path(src, traj, sensor))
        frame = pd.read_csv(csv_path(src, traj, "DVL"))
        velocity = COLUMNS["DVL"][1:]
        frame[velocity] *= 1.5
        frame.to_csv(csv_path(dst, traj, "DVL"), index=False)


def test_search_cannot_see_the_test_set(run_cli, search_cfg, akit_root, parse_cache, tmp_path):
    """The same search on the real data and on data whose test trajectories differ: the same trials."""
    test_ids = list(search_cfg.split.test)
    altered = tmp_path / "akit-test-altered"
    altered_copy(akit_root, altered, test_ids)
    tpe = ("hydra.sweeper.n_trials=3", "hydra.sweeper.sampler.n_startup_trials=1")  # trials 1, 2 from TPE
    found = {}
    for name, root in (("real", akit_root), ("altered", altered)):
        # Own study file, MLflow store and sweep folder; one parse cache: it is keyed by the files' contents.
        code, _ = run_cli(*TINY, *tpe, f"data.root={root}", f"hparams_search.storage={tmp_path}/{name}.json",
                          f"logger.mlflow.tracking_uri=sqlite:///{tmp_path}/{name}.db",
                          f"hydra.sweep.dir={tmp_path}/multirun-{name}", epochs=1)
        assert code == 0
        found[name] = (study_trials(tmp_path / f"{name}.json", search_cfg.search),
                       runs_in(f"sqlite:///{tmp_path}/{name}.db", f"tags.search = '{search_cfg.search}'",
                               jobs_only=True),
                       results(tmp_path / f"multirun-{name}"))
    for i in test_ids:  # the altered files were read, not the cached real ones
        real, changed = load_trajectory(akit_root, i, parse_cache), load_trajectory(altered, i, parse_cache)
        np.testing.assert_allclose(changed.velocity, 1.5 * real.velocity, rtol=1e-12)
        np.testing.assert_array_equal(changed.gt, real.gt)
    (real_trials, real_runs, real_best), (altered_trials, altered_runs, altered_best) = found["real"], found["altered"]
    assert [t.state for t in real_trials] == [TrialState.COMPLETE] * 3
    # Bit for bit: the objective of every trial, hence TPE's choices after the first, and the best.
    assert [t.values for t in altered_trials] == [t.values for t in real_trials]
    assert [t.params for t in altered_trials] == [t.params for t in real_trials]
    assert altered_best == real_best
    # ...while the test scores of the same trials differ: the alteration was real and the trials did test on it.
    assert len(real_runs) == len(altered_runs) == 3
    for real_run, altered_run in zip(real_runs, altered_runs, strict=True):
        assert altered_run.data.metrics["val/vrmse_best"] == real_run.data.metrics["val/vrmse_best"]
        assert not math.isclose(altered_run.data.metrics["test/vrmse"], real_run.data.metrics["test/vrmse"],
                                rel_tol=1e-3)


def test_search_resumes_its_study(run_cli, search_cfg, tmp_path):
    storage = f"hparams_search.storage={tmp_path}/study.json"
    assert run_cli(*TINY, storage, "hydra.sweeper.n_trials=1", f"hydra.sweep.dir={tmp_path}/first", epochs=1)[0] == 0
    code, uri = run_cli(*TINY, storage, "hydra.sweeper.n_trials=2", f"hydra.sweep.dir={tmp_path}/second", epochs=1)
    assert code == 0
    trials = study_trials(tmp_path / "study.json", search_cfg.search)
    assert [t.number for t in trials] == [0, 1, 2] and {t.state for t in trials} == {TrialState.COMPLETE}
    # A resumed study does not repeat the points already tried (plain TPESampler(seed) would: see below).
    assert len({t.params["model.optimizer.lr"] for t in trials}) == 3
    assert len(runs_in(uri, f"tags.search = '{search_cfg.search}'", jobs_only=True)) == 3
    best = min(trials, key=lambda t: t.value)
    assert results(tmp_path / "second") == {"name": "optuna", "best_params": best.params, "best_value": best.value}


def test_diverged_trial_is_a_failure_not_the_best(run_cli, search_cfg, tmp_path):
    storage = f"hparams_search.storage={tmp_path}/study.json"
    assert run_cli(*TINY, storage, "hydra.sweeper.n_trials=1", f"hydra.sweep.dir={tmp_path}/first", epochs=1)[0] == 0
    # lr=1e12 diverges: its metrics are NaN, the run fails (checks.check_metrics), the trial is no result.
    code, uri = run_cli(*TINY, storage, "hydra.sweeper.n_trials=1", "model.optimizer.lr=1e12",
                        f"hydra.sweep.dir={tmp_path}/second", epochs=1)
    assert code == 0  # the search goes on past a failed trial
    good, diverged = study_trials(tmp_path / "study.json", search_cfg.search)
    assert (good.state, diverged.state, diverged.values) == (TrialState.COMPLETE, TrialState.FAIL, None)
    runs = runs_in(uri, f"tags.search = '{search_cfg.search}'", jobs_only=True)
    assert [r.info.status for r in runs] == ["FINISHED", "FAILED"]
    assert all(math.isfinite(v) for v in runs[-1].data.metrics.values())  # no NaN was logged
    assert results(tmp_path / "second")["best_value"] == good.value


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_objective_fails_the_job(value):
    job = JobReturn(status=JobStatus.COMPLETED, _return_value=value)
    FailNonFinite().on_job_end(None, job)
    assert job.status == JobStatus.FAILED
    with pytest.raises(ValueError, match="objective is"):
        _ = job.return_value  # what the sweeper reads: it then tells Optuna FAIL


def test_finite_objective_is_untouched():
    job = JobReturn(status=JobStatus.COMPLETED, _return_value=0.25)
    FailNonFinite().on_job_end(None, job)
    assert (job.status, job.return_value) == (JobStatus.COMPLETED, 0.25)


SPACE = {"lr": LogUniformDistribution(1e-4, 1e-2), "lambda_ls": UniformDistribution(0.0, 1.0),
         "widths": CategoricalDistribution(["[8,8]", "[16,16]"])}


def optimize(path, n: int, sampler_class=ResumableTPESampler) -> optuna.Study:
    """n more trials of a synthetic objective, as the sweeper asks and tells them, in a study kept at path."""
    study = optuna.create_study(study_name="s", storage=JsonStorage(path), sampler=sampler_class(seed=0),
                                load_if_exists=True)
    for _ in range(n):
        trial = study.ask()
        for name, distribution in SPACE.items():
            trial._suggest(name, distribution)
        if trial.params["lambda_ls"] > 0.8:
            study.tell(trial, state=TrialState.FAIL)
        else:
            study.tell(trial, values=[trial.params["lr"] * (1 + trial.params["lambda_ls"])])
    return study


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
def test_storage_resumes_as_if_uninterrupted(tmp_path):
    optimize(tmp_path / "split.json", 4)
    resumed = optimize(tmp_path / "split.json", 12)  # 10 random start-up trials (complete ones), then TPE
    whole = optimize(tmp_path / "whole.json", 16)
    assert [t.params for t in resumed.trials] == [t.params for t in whole.trials]
    assert [(t.state, t.values) for t in resumed.trials] == [(t.state, t.values) for t in whole.trials]
    reloaded = optuna.load_study(study_name="s", storage=JsonStorage(tmp_path / "split.json"))
    assert len(reloaded.trials) == 16 and TrialState.FAIL in {t.state for t in reloaded.trials}
    complete = [t for t in reloaded.trials if t.state == TrialState.COMPLETE]
    assert reloaded.best_value == min(t.value for t in complete)  # never a FAIL trial
    assert reloaded.trials[3].distributions == SPACE


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
def test_a_resumed_search_whose_parameter_changed_its_kind_stops(tmp_path):
    """As within one process: a parameter loaded as a float may not come back as a choice (nor the choices change)."""
    optimize(tmp_path / "s.json", 2)
    study = optuna.load_study(study_name="s", storage=JsonStorage(tmp_path / "s.json"), sampler=ResumableTPESampler(0))
    trial = study.ask()
    trial.suggest_float("lambda_ls", 0.0, 2.0)  # a wider range of the same kind is the same parameter
    with pytest.raises(ValueError, match="different distribution kind"):
        trial.suggest_categorical("lr", [0.1, 0.2])
    with pytest.raises(ValueError, match="dynamic value space"):
        trial.suggest_categorical("widths", ["[8,8]"])


def test_plain_tpe_repeats_itself_on_resume(tmp_path):
    """Why ResumableTPESampler: TPESampler(seed) restarts its generator, so start-up trials repeat."""
    optimize(tmp_path / "s.json", 2, optuna.samplers.TPESampler)
    study = optimize(tmp_path / "s.json", 2, optuna.samplers.TPESampler)
    assert [t.params for t in study.trials[2:]] == [t.params for t in study.trials[:2]]


def test_storage_refuses_a_file_another_search_wrote(tmp_path):
    first, second = JsonStorage(tmp_path / "s.json"), JsonStorage(tmp_path / "s.json")
    study = optuna.create_study(study_name="a", storage=first)
    study.tell(study.ask(), values=[1.0])  # a finished trial: first writes the file
    other = optuna.create_study(study_name="b", storage=second)
    with pytest.raises(ConfigError, match="written by another search"):  # one process: no lock between them
        other.tell(other.ask(), values=[2.0])


def test_storage_names_a_broken_file(tmp_path):
    (tmp_path / "s.json").write_text("{not json")
    with pytest.raises(ConfigError, match="not an Optuna study file"):
        JsonStorage(tmp_path / "s.json")
