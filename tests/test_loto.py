"""Leave-one-trajectory-out: the fold rule, the study's sweep, a bad fold, and the report on a tiny real store."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import mlflow
import pandas as pd
import pytest
from conftest import call_main, quick_drift
from dvl_deeponet.conf import LOTO_TRAJECTORIES
from helpers import assert_clean_failure, predictions, runs_in, vrmse_of_mean
from omegaconf import OmegaConf
from test_studies import sweep_jobs

from dvl_deeponet.data.layout import N_TRAJECTORIES

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

ALL = set(range(1, 14))
SPLITS = Path(__file__).resolve().parents[1] / "conf" / "split"


def test_every_trajectory_is_tested_once_and_validates_the_two_folds_after_it(compose_cfg):
    cfg = compose_cfg("split=loto")
    tested, validated = Counter(), Counter()
    for fold in range(1, 14):
        cfg.split.fold = fold  # the lists follow the fold (the loto resolver of conf/__init__.py)
        train, val, test = (set(cfg.split[name]) for name in ("train", "val", "test"))
        assert cfg.split.name == f"L{fold}" and test == {fold}
        assert val == {(fold - 2 - 1) % 13 + 1, (fold - 1 - 1) % 13 + 1}  # the two before it, cyclically
        assert len(train) == 10 and not train & (val | test) and not val & test and train | val | test == ALL
        tested.update(test)
        validated.update(val)
    assert tested == dict.fromkeys(ALL, 1) and validated == dict.fromkeys(ALL, 2)
    assert LOTO_TRAJECTORIES == N_TRAJECTORIES
    # The paper's Table 7 rule: L4, L2 and L9 validate on the pairs of S1, S2 and S3.
    for fold, paper in [(4, "S1"), (2, "S2"), (9, "S3")]:
        cfg.split.fold = fold
        assert list(cfg.split.val) == list(OmegaConf.load(SPLITS / f"{paper}.yaml").val)


def test_the_study_sweeps_13_folds_of_one_scenario(compose_cfg):
    cfg = compose_cfg("experiment=loto", "seeds=3", "members=1")  # one job per seed
    assert cfg.study == "loto" and cfg.variant.name == "I" and cfg.split.name == "L1"
    jobs = sweep_jobs(cfg)
    assert len(jobs) == 13 * 12 * 3
    assert {o for job in jobs for o in job if o.startswith("split.fold=")} == {f"split.fold={i}" for i in ALL}
    models = {o.removeprefix("model=") for job in jobs for o in job if o.startswith("model=")}
    assert models == {"ls", "ls_calibrated", "kf", "ins", "deeponet", "deeponet_gate", "deeponet_beam_gate",
                      "deeponet_kf_aug", "cnn_kf_aug", "cnn_kf_aug_gate", "cnn_kf_aug_beam_gate", "cnn_kf_aug_anchored"}
    assert compose_cfg("experiment=loto", "variant=III").variant.name == "III"


@pytest.mark.parametrize(("fold", "expected"), [("14", "a fold (the test trajectory) from 1 to 13"),  # past the last
                                               ("nine", "a whole number")])  # not a number: the schema's type
def test_a_fold_outside_1_to_13_is_one_clean_error(run_cli, capsys, fold, expected):
    code, uri = run_cli("split=loto", f"split.fold={fold}", "model=ls")
    assert_clean_failure(code, uri, capsys, f"split.fold={fold}: expected {expected}")


# ---------------------------------------------------------------- the report on two folds


@pytest.fixture(scope="module")
def loto(akit_root, tmp_path_factory):
    """Folds L1 and L9 of the study (LS, KF, DeepONet-I; 1 epoch, 2 seeds) and their report: (runs, table, md)."""
    tmp = tmp_path_factory.mktemp("loto")
    uri, previous = f"sqlite:///{tmp}/mlflow.db", mlflow.get_tracking_uri()
    common = [f"data.root={akit_root}", f"data.cache_dir={tmp}/cache"]
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp)  # MLflow puts a new experiment's artifacts under ./mlruns
        assert call_main(["dvl_deeponet.run", "-m", "experiment=loto", "split.fold=1,9", "model=ls,kf,deeponet",
                          "seeds=2", "trainer.max_epochs=1", "trainer.enable_progress_bar=false", *quick_drift(1),
                          f"logger.mlflow.tracking_uri={uri}", f"hydra.sweep.dir={tmp}/multirun", *common]) == 0
        from dvl_deeponet.report import main

        assert call_main(["dvl_deeponet.report", "study=loto", f"tracking_uri={uri}", f"out_dir={tmp}/reports",
                          f"data_root={akit_root}", f"cache_dir={tmp}/cache"], main) == 0
    mlflow.set_tracking_uri(previous)
    runs = pd.DataFrame([{"run_id": r.info.run_id, "model": r.data.tags["model"], "split": r.data.tags["split"],
                          **r.data.metrics} for r in runs_in(uri, "tags.study = 'loto'", jobs_only=True)])
    folder = tmp / "reports" / "loto"
    table = pd.read_csv(folder / "table.csv")
    return runs, table, (folder / "table.md").read_text(), uri


def seeds_rows(table: pd.DataFrame, kind: str) -> pd.DataFrame:
    """The rows of one kind (fold, mean) of the estimators over seeds, without their seed ensembles."""
    return table[(table["kind"] == kind) & ~table["ensemble"]]


def test_each_cell_is_its_held_out_trajectorys_test_vrmse(loto):
    runs, table, md, _ = loto
    assert sorted(runs.groupby("model").size().items()) == [("deeponet", 4), ("kf", 2), ("ls", 2)]
    folds = seeds_rows(table, "fold").set_index(["model", "trajectory"])
    for (model, split), rows in runs.groupby(["model", "split"]):
        i = int(split.removeprefix("L"))
        row = folds.loc[(model, i)]
        assert row["split"] == split and row["n"] == len(rows)
        assert row["vrmse_mean"] == pytest.approx(rows["test/vrmse"].mean(), rel=1e-9)  # T<i> alone is the test
        assert row["vrmse_std"] == pytest.approx(rows["test/vrmse"].std() if len(rows) > 1 else 0.0)
    header = next(line for line in md.splitlines() if line.startswith("| Scenario | Estimator | T1 |"))
    assert all(f"| T{i} |" in header for i in range(1, 14))  # 13 columns, runs or not
    deeponet = next(line for line in md.splitlines() if line.startswith("| I | DVL-DeepONet-I |"))
    ls = next(line for line in md.splitlines() if line.startswith("| I | Classical LS |"))
    assert deeponet.count("±") == 2 and "±" not in ls  # one run shows no spread
    assert [c.strip() for c in ls.split("|")].count("--") >= 11  # the folds not run
    assert ("Drift (% of distance)" in header) == ("test/drift_pct" in runs)  # only where the runs log drift


def test_mean_worst_counts_and_ratio_match_the_runs(loto):
    runs, table, _, _ = loto
    per_fold = runs.groupby(["model", "split"])["test/vrmse"].mean().unstack("split")  # model x fold
    means = seeds_rows(table, "mean").set_index("model")
    for model, scores in per_fold.iterrows():
        row = means.loc[model]
        assert row["vrmse_mean"] == pytest.approx(scores.mean(), rel=1e-9)
        assert row["worst_vrmse"] == pytest.approx(scores.max())
        assert f"L{int(row['worst_trajectory'])}" == scores.idxmax()
        assert row["ratio_ls"] == pytest.approx(scores.mean() / per_fold.loc["ls"].mean(), rel=1e-9)
        for reference in ("kf", "ls"):
            if model != reference:
                assert row[f"worse_{reference}_count"] == (scores > per_fold.loc[reference]).sum()
                assert row[f"worse_{reference}_of"] == 2
    drift = runs.groupby(["model", "split"])["test/drift_pct"].mean().unstack("split")
    for model, values in drift.drop(index="ls").iterrows():  # the drift target: at most half of LS's drift
        assert means.loc[model, "drift_half_ls_count"] == (values <= 0.5 * drift.loc["ls"]).sum()
        assert means.loc[model, "drift_half_ls_of"] == 2


def test_the_seed_ensemble_is_an_estimator_of_each_fold(loto, tmp_path):
    runs, table, md, uri = loto
    ensemble = table[table["ensemble"] & (table["kind"] == "fold")].set_index("split")
    assert set(ensemble["model"]) == {"deeponet"} and set(ensemble["estimator"]) == {"DVL-DeepONet-I ensemble (2)"}
    for split, members in runs[runs["model"] == "deeponet"].groupby("split"):
        store = {"uri": uri}
        for subset, key in (("test", "vrmse_mean"), ("val", "val_vrmse_mean")):
            frames = [predictions(store, r, subset, tmp_path) for r in members["run_id"]]
            assert ensemble.loc[split, key] == pytest.approx(vrmse_of_mean(frames), rel=1e-9)
    row = next(line for line in md.splitlines() if line.startswith("| I | DVL-DeepONet-I ensemble (2) |"))
    assert "±" not in row  # one value per fold


def test_the_pick_is_the_lowest_mean_validation_score(loto):
    runs, table, md, _ = loto
    score = runs.groupby(["model", "split"])["val/vrmse_best"].mean().groupby("model").mean()
    means = seeds_rows(table, "mean").set_index("model")
    assert means["val_vrmse_mean"].to_dict() == pytest.approx(score.to_dict(), rel=1e-9)
    ensemble = table[table["ensemble"] & (table["kind"] == "fold")]
    score["ensemble"] = ensemble["val_vrmse_mean"].mean()  # its fold scores are checked above
    picked = table[(table["kind"] == "mean") & table["picked"]]
    assert len(picked) == 1 and bool(picked["ensemble"].iloc[0]) == (score.idxmin() == "ensemble")
    assert picked["model"].iloc[0] == ("deeponet" if score.idxmin() == "ensemble" else score.idxmin())
    name = picked["estimator"].iloc[0]
    assert f"Scenario I, chosen on validation: {name} (mean validation VRMSE over the folds {score.min():.3f})" in md
    assert "cover the folds L1, L9" in md and means.loc["ls", "worse_ls_of"] == 0  # LS is no worse than itself
