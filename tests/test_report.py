"""The report: tiny multiruns of each study through the real entry point -> tables, figures, one MLflow run."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import call_main, quick_drift
from helpers import predictions, runs_in, vrmse_of_mean
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from dvl_deeponet.tracking.versions import upgraded_runs

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

# Each study shrunk to a few one-epoch runs with two seeds (model-based ones run for seed 0 only).
# dvl_only is left out on purpose: a study=all report must skip a study without runs.
STUDIES = {
    "noise_resilient": ["model=ls,kf,deeponet"],
    "beam_recovery": ["model=elc,deeponet"],
    "window_ablation": ["data.window=2,4"],
    "cross_validation": ["model=ls,deeponet", "split=S1,S2"],
    # LS x III is skipped by design (fewer than three beams); ls and kf run once (seed 0), deeponet twice.
    "beyond": ["model=ls,kf,deeponet", "variant=I,III", "split=S1,S2"],
}
METRICS = ["vrmse", "vmae", "r2", "vaf"]
REPO = Path(__file__).resolve().parents[1]
SPLITS = REPO / "conf" / "split"


@pytest.fixture(scope="module")
def store(akit_root, tmp_path_factory):
    """A temporary MLflow store holding one tiny multirun per study (dvl_only excepted)."""
    tmp = tmp_path_factory.mktemp("report")
    uri = f"sqlite:///{tmp}/mlflow.db"
    previous = mlflow.get_tracking_uri()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp)  # MLflow puts the artifacts of a new experiment under ./mlruns
        for study, overrides in STUDIES.items():
            code = call_main(["dvl_deeponet.run", "-m", f"experiment={study}", "seeds=2", "trainer.max_epochs=1",
                              "trainer.enable_progress_bar=false", f"logger.mlflow.tracking_uri={uri}",
                              f"hydra.sweep.dir={tmp}/multirun/{study}", f"data.root={akit_root}",
                              f"data.cache_dir={tmp}/cache", *quick_drift(1), *overrides])
            assert code == 0, study
    yield {"tmp": tmp, "uri": uri, "akit": akit_root}
    mlflow.set_tracking_uri(previous)


def run_report(store, *overrides: str) -> tuple[int, str, str]:
    """`python -m dvl_deeponet.report OVERRIDES` on the store: (exit code, stdout, stderr)."""
    from dvl_deeponet.report import main

    out, err = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        mp.chdir(store["tmp"])
        code = call_main(["dvl_deeponet.report", f"tracking_uri={store['uri']}", f"data_root={store['akit']}",
                          f"cache_dir={store['tmp']}/cache", *overrides], main)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def report_all(store):
    out_dir = store["tmp"] / "reports"
    code, stdout, _ = run_report(store, "study=all", f"out_dir={out_dir}")
    assert code == 0
    return out_dir, stdout


def study_runs(store, study: str) -> pd.DataFrame:
    """The study's runs read back with MlflowClient: tags and test metrics, and the test trajectories' scores
    from each run's table (T<i>/<name>), one row per run (the sweep's parent run, tag role=sweep, left out)."""
    client = MlflowClient(store["uri"])
    experiment = client.get_experiment_by_name("dvl-deeponet")
    runs = [r for r in client.search_runs([experiment.experiment_id], f"tags.study = '{study}'")
            if r.data.tags.get("role") != "sweep"]

    def trajectories(run) -> dict[str, float]:
        table = client.load_table(experiment.experiment_id, "test_trajectories.json", [run.info.run_id])
        return {f"T{int(row['trajectory'])}/{name}": row[name] for _, row in table.iterrows() for name in table
                if name != "trajectory"}

    return pd.DataFrame([{"run_id": run.info.run_id, **run.data.tags, **trajectories(run),
                          **{k.removeprefix("test/"): v for k, v in run.data.metrics.items()}} for run in runs])


def test_every_table_and_figure_is_written(report_all):
    out_dir, stdout = report_all
    for study in STUDIES:
        for ext in ("md", "csv", "tex"):
            assert (out_dir / study / f"table.{ext}").stat().st_size > 0, (study, ext)
    for figure in ["noise_resilient/fig4_vae_T4_T5.png", "window_ablation/fig5_window.png",
                   "beyond/fig_beyond.png", "figures/fig3_trajectories.png", "figures/fig6_test_trajectories.png"]:
        assert (out_dir / figure).stat().st_size > 0, figure
    summary = (out_dir / "README.md").read_text()
    assert all(title in summary for title in ["Table 4.", "Table 6.", "Table 8.", "Fig. 5.", "Beyond the paper"])
    assert "(beyond/fig_beyond.png)" in summary  # the README links the figure from one folder up
    assert not (out_dir / "dvl_only").exists() and "no runs of dvl_only" in stdout
    assert str(out_dir.resolve()) in stdout  # it says where the files went
    assert r"\begin{tabular}" in (out_dir / "noise_resilient" / "table.tex").read_text()


def test_table3_means_and_gain_match_the_runs(store, report_all):
    table = pd.read_csv(report_all[0] / "noise_resilient" / "table.csv").set_index("model")
    runs = study_runs(store, "noise_resilient")
    assert set(table.index) == {"ls", "kf", "deeponet"}  # the command line shrank the sweep's model axis
    assert list(table.index) == ["ls", "kf", "deeponet"]  # the paper's order, the Kalman filter after LS
    assert table.loc["ls", "n"] == table.loc["kf", "n"] == 1 and table.loc["deeponet", "n"] == 2
    assert table.loc["ls", "vrmse_std"] == 0.0  # one model-based run, shown as it is
    assert np.isnan(table.loc["kf", "vrmse_paper"])  # not in the paper
    for model, rows in runs.groupby("model"):
        for metric in METRICS:
            assert table.loc[model, f"{metric}_mean"] == pytest.approx(rows[metric].mean(), rel=1e-9)
        assert table.loc[model, "vrmse_std"] == pytest.approx(rows["vrmse"].std() if len(rows) > 1 else 0.0)
    ls, deeponet = table.loc["ls", "vrmse_mean"], table.loc["deeponet", "vrmse_mean"]
    assert table.loc["ls", "gain"] == pytest.approx((ls - deeponet) / ls * 100)
    assert np.isnan(table.loc["deeponet", "gain"])
    assert table.loc["ls", "vrmse_paper"] == 0.129 and table.loc["ls", "gain_paper"] == 18
    markdown = (report_all[0] / "noise_resilient" / "table.md").read_text()
    assert "| -- |" in markdown
    ls_row = next(line for line in markdown.splitlines() if line.startswith("| Classical LS"))
    deeponet_row = next(line for line in markdown.splitlines() if line.startswith("| DVL-DeepONet"))
    assert "±" not in ls_row and "±" in deeponet_row  # one run has no spread; two seeds have


def test_table5_ls_is_undefined_and_elc_has_the_paper_row(report_all):
    folder = report_all[0] / "beam_recovery"
    table = pd.read_csv(folder / "table.csv").set_index("model")
    assert table.loc["ls", "note"].startswith("undefined") and "rank(H_p) < 3" in table.loc["ls", "note"]
    assert np.isnan(table.loc["ls", "vrmse_mean"])
    assert table.loc["elc-zero_sway", "vrmse_paper"] == 1.798
    ls_row = next(line for line in (folder / "table.md").read_text().splitlines() if "Classical LS" in line)
    assert "undefined" in ls_row and "0." not in ls_row  # no number for LS


def test_table7_and_fig5_numbers_match_the_runs(store, report_all):
    cv = pd.read_csv(report_all[0] / "cross_validation" / "table.csv")
    runs = study_runs(store, "cross_validation")
    for (split, model), rows in runs.groupby(["split", "model"]):
        row = cv[(cv["split"] == split) & (cv["model"] == model)].iloc[0]
        for axis in "xyz":
            assert row[f"rmse_{axis}_mean"] == pytest.approx(rows[f"rmse_{axis}"].mean(), rel=1e-9)
    per_split = cv[cv["split"] != "average"].set_index(["split", "model"])["vrmse_mean"]
    gains = [(per_split[s, "ls"] - per_split[s, "deeponet"]) / per_split[s, "ls"] * 100 for s in ("S1", "S2")]
    average = cv[(cv["split"] == "average") & (cv["model"] == "deeponet")].iloc[0]
    assert average["improvement"] == pytest.approx(np.mean(gains)) and average["improvement_paper"] == 21

    window = pd.read_csv(report_all[0] / "window_ablation" / "table.csv").set_index("window")
    runs = study_runs(store, "window_ablation").astype({"window": int})
    assert list(window.index) == [2, 4]
    for w, rows in runs.groupby("window"):
        assert window.loc[w, "vrmse_mean"] == pytest.approx(rows["vrmse"].mean(), rel=1e-9)
    assert window.loc[2, "vrmse_paper"] == 0.105


def test_the_report_is_one_mlflow_run_with_its_files(store, report_all):
    client = MlflowClient(store["uri"])
    experiment = client.get_experiment_by_name("dvl-deeponet-reports")  # apart from the training runs
    (run,) = client.search_runs([experiment.experiment_id], "tags.study = 'report' and tags.reported_study = 'all'")
    assert run.info.run_name == "report-all"
    run_id = run.info.run_id
    logged = {a.path for folder in ("noise_resilient", "figures") for a in client.list_artifacts(run_id, folder)}
    assert {"noise_resilient/table.csv", "noise_resilient/fig4_vae_T4_T5.png",
            "figures/fig3_trajectories.png"} <= logged
    assert "README.md" in {a.path for a in client.list_artifacts(run_id)}


def test_one_study_without_the_data_skips_only_the_maps(store, tmp_path):
    code, stdout, _ = run_report(store, "study=window_ablation", f"out_dir={tmp_path}",
                                 f"data_root={tmp_path}/no-data")
    assert code == 0 and "maps (Figs. 3, 6) skipped" in stdout
    assert (tmp_path / "window_ablation" / "fig5_window.png").is_file()
    assert not (tmp_path / "figures").exists() and not (tmp_path / "README.md").exists()


@pytest.mark.parametrize(("study", "message"), [("nonsense", "error: unknown study 'nonsense'"),
                                                ("dvl_only", "error: no FINISHED runs with tag study=dvl_only")])
def test_unknown_or_empty_study_exits_2_with_one_line(store, tmp_path, study, message):
    code, _, stderr = run_report(store, f"study={study}", f"out_dir={tmp_path}")
    lines = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert code == 2 and len(lines) == 1 and lines[0].startswith(message)
    assert not any(tmp_path.iterdir())  # nothing written


# ---------------------------------------------------------------- beyond the paper


def beyond_table(report_all) -> pd.DataFrame:
    return pd.read_csv(report_all[0] / "beyond" / "table.csv")


def test_beyond_means_ratio_to_ls_and_validation_match_the_runs(store, report_all):
    table = beyond_table(report_all)
    seeds = table[(table["kind"] == "seeds") & (table["n"] > 0)].set_index(["variant", "split", "model"])
    runs = study_runs(store, "beyond")
    client = MlflowClient(store["uri"])
    runs["val_min"] = [min(m.value for m in client.get_metric_history(r, "val/vrmse")) for r in runs["run_id"]]
    assert len(seeds) == len(runs.groupby(["variant", "split", "model"])) == 10  # 2 splits x (3 in I + 2 in III)
    assert not ((runs["variant"] == "III") & (runs["model"] == "ls")).any()
    for (variant, split, model), rows in runs.groupby(["variant", "split", "model"]):
        row = seeds.loc[variant, split, model]
        assert row["n"] == (1 if model in ("ls", "kf") else 2)
        assert row["vrmse_mean"] == pytest.approx(rows["vrmse"].mean(), rel=1e-9)
        # val/vrmse_best is the kept checkpoint's val/vrmse as epochs.BestScore holds it (float32)
        assert row["val_vrmse_mean"] == pytest.approx(rows["val_min"].mean(), rel=1e-6)
        if variant == "I":
            ls = runs[(runs["variant"] == "I") & (runs["split"] == split) & (runs["model"] == "ls")]["vrmse"]
            assert row["ratio_ls"] == pytest.approx(rows["vrmse"].mean() / ls.mean(), rel=1e-9)
            assert row["target_met"] == (row["ratio_ls"] <= 0.55)
        else:
            assert np.isnan(row["ratio_ls"]) and row["target_met"] == (row["vrmse_mean"] <= 0.085)


def test_beyond_counts_the_test_trajectories_worse_than_the_filter(store, report_all):
    table = beyond_table(report_all)
    seeds = table[(table["kind"] == "seeds") & (table["n"] > 0)].set_index(["variant", "split", "model"])
    runs = study_runs(store, "beyond")
    checked = 0
    for (variant, split, model), rows in runs[runs["model"] != "kf"].groupby(["variant", "split", "model"]):
        kf = runs[(runs["variant"] == variant) & (runs["split"] == split) & (runs["model"] == "kf")]
        test = OmegaConf.load(SPLITS / f"{split}.yaml").test
        worse = [f"T{i}" for i in test if rows[f"T{i}/vrmse"].mean() > kf[f"T{i}/vrmse"].mean()]
        row = seeds.loc[variant, split, model]
        assert (row["worse_kf"] if worse else "") == " ".join(worse)  # '' reads back from the CSV as NaN
        assert row["compared_kf"] == len(test) and (worse or pd.isna(row["worse_kf"]))
        checked += 1
    assert checked == 6  # 2 splits x (LS and DeepONet in I, DeepONet in III)
    assert pd.isna(seeds.xs("kf", level="model")["worse_kf"]).all()
    md = (report_all[0] / "beyond" / "table.md").read_text()
    assert "| Worse than KF |" in md and " of 4" in md  # two test trajectories in each of S1, S2


def test_beyond_ensemble_is_the_mean_of_its_members_predictions(store, report_all, tmp_path):
    table = beyond_table(report_all)
    ensembles = table[table["kind"] == "ensemble"].set_index(["variant", "split"])
    assert set(ensembles["model"]) == {"deeponet"} and len(ensembles) == 4  # model-based ones have one run
    assert set(ensembles["estimator"]) == {"DVL-DeepONet-I ensemble (2)", "DVL-DeepONet-III ensemble (2)"}
    runs = study_runs(store, "beyond")
    for (variant, split), members in runs[runs["model"] == "deeponet"].groupby(["variant", "split"]):
        row = ensembles.loc[variant, split]
        test = [predictions(store, r, "test", tmp_path) for r in members["run_id"]]
        val = [predictions(store, r, "val", tmp_path) for r in members["run_id"]]
        assert row["n"] == 2 and row["vrmse_mean"] == pytest.approx(vrmse_of_mean(test), rel=1e-9)
        for i in OmegaConf.load(SPLITS / f"{split}.yaml").test:  # and on each test trajectory
            alone = [frame.xs(i, level="trajectory", drop_level=False) for frame in test]
            assert row[f"T{i}/vrmse_mean"] == pytest.approx(vrmse_of_mean(alone), rel=1e-9)
        assert row["val_vrmse_mean"] == pytest.approx(vrmse_of_mean(val), rel=1e-9)
        assert set(val[0].index.get_level_values("trajectory")) == set(OmegaConf.load(SPLITS / f"{split}.yaml").val)
    md = (report_all[0] / "beyond" / "table.md").read_text()
    assert "DVL-DeepONet-I ensemble (2)" in md and "(ensemble of 2)" in md


def test_validation_predictions_are_the_kept_checkpoints(store, tmp_path):
    """Each run's val_predictions.csv scores the val/vrmse of the checkpoint it kept (its minimum)."""
    runs = study_runs(store, "beyond")
    client = MlflowClient(store["uri"])
    for run_id in runs["run_id"]:
        kept = min(m.value for m in client.get_metric_history(run_id, "val/vrmse"))
        assert vrmse_of_mean([predictions(store, run_id, "val", tmp_path)]) == pytest.approx(kept, rel=1e-5)


def test_beyond_ls_is_undefined_under_iii(report_all):
    folder = report_all[0] / "beyond"
    table = beyond_table(report_all)
    ls = table[(table["model"] == "ls") & (table["variant"] == "III")]
    assert list(ls["split"]) == ["S1", "S2"] and (ls["n"] == 0).all()
    assert ls["note"].str.startswith("undefined").all() and ls["note"].str.contains("rank\\(H_p\\) < 3").all()
    assert ls["vrmse_mean"].isna().all() and table.loc[table["variant"] == "III", "ratio_ls"].isna().all()
    lines = (folder / "table.md").read_text().splitlines()
    ls_row = next(line for line in lines if line.startswith("| III | Classical LS |"))
    assert "undefined" in ls_row and "0." not in ls_row
    kf_row = next(line for line in lines if line.startswith("| III | Kalman filter |"))
    assert "undefined (no LS)" in kf_row  # no ratio under III: the absolute VRMSE counts
    assert r"\begin{tabular}" in (folder / "table.tex").read_text()
    assert (folder / "fig_beyond.png").stat().st_size > 0


def test_beyond_names_the_validation_pick_and_the_targets(store, report_all, tmp_path):
    text = (report_all[0] / "beyond" / "table.md").read_text()
    assert "Validation VRMSE per split (model selection uses these only)" in text
    assert "target ≤ 0.55 × LS on every split" in text and "target ≤ 0.085 m/s on every split" in text
    assert "not model selection" in text and "cover S1, S2" in text
    runs = study_runs(store, "beyond")
    client = MlflowClient(store["uri"])
    runs["val_min"] = [min(m.value for m in client.get_metric_history(r, "val/vrmse")) for r in runs["run_id"]]
    names = {"ls": "Classical LS", "kf": "Kalman filter", "deeponet": "DVL-DeepONet-{}",
             "ensemble": "DVL-DeepONet-{} ensemble (2)"}
    for variant, rows in runs.groupby("variant"):
        score = rows.groupby(["model", "split"])["val_min"].mean().groupby("model").mean()
        members = rows[rows["model"] == "deeponet"].groupby("split")["run_id"]
        score["ensemble"] = np.mean([vrmse_of_mean([predictions(store, r, "val", tmp_path) for r in ids])
                                     for _, ids in members])
        best = names[score.idxmin()].format(variant)
        line = next(line for line in text.splitlines() if line.startswith(f"Scenario {variant},"))
        assert f"Chosen on validation: {best} (mean validation VRMSE over the splits {score.min():.3f})" in line


def test_an_ensemble_needs_identical_test_rows():
    from dvl_deeponet.report.ensemble import ensemble_vrmse

    frame = pd.DataFrame({"trajectory": [4, 4, 5], "t": [19.0, 20.0, 19.0],
                          **{f"v_true_{a}": [1.0, 2.0, 3.0] for a in "xyz"},
                          **{f"v_pred_{a}": [1.5, 2.0, 3.0] for a in "xyz"}})
    other = frame.assign(**{f"v_pred_{a}": [0.5, 2.0, 4.0] for a in "xyz"})
    value, why = ensemble_vrmse({0: frame, 1: other.iloc[::-1]})  # row order does not matter
    assert why == "" and value == pytest.approx(np.sqrt(3 * 0.5**2 / 3))
    value, why = ensemble_vrmse({0: frame, 1: other.assign(t=[19.0, 21.0, 19.0])})
    assert np.isnan(value) and "not the same test epochs" in why


def as_read(runs: pd.DataFrame) -> pd.DataFrame:
    """Runs of an earlier release (no schema tag) as the report reads them: through tracking.versions."""
    return upgraded_runs(runs.assign(**{"metrics.val/vrmse_best": 0.1}), client=None)


def test_gain_is_against_the_deeponet_of_the_same_split_and_window():
    from dvl_deeponet.report.studies.comparison import comparison_table

    rows = [("ls", "S1", 2, 0.124), ("deeponet", "S1", 2, 0.100), ("ls", "S2", 2, 0.127), ("deeponet", "S2", 2, 0.070),
            ("deeponet", "S2", 6, 0.060), ("cnn", "S2", 6, 0.080)]
    runs = as_read(pd.DataFrame([{"tags.model": m, "tags.variant": "I", "tags.split": s, "tags.window": str(w),
                                  **{f"metrics.test/{k}": v for k in METRICS}} for m, s, w, v in rows]))
    table = comparison_table(runs, "Table 4").set_index(["model", "split", "window"])
    assert table.loc[("ls", "S1", 2), "gain"] == pytest.approx((0.124 - 0.100) / 0.124 * 100)
    assert table.loc[("ls", "S2", 2), "gain"] == pytest.approx((0.127 - 0.070) / 0.127 * 100)  # not S1's DeepONet
    assert table.loc[("cnn", "S2", 6), "gain"] == pytest.approx((0.080 - 0.060) / 0.080 * 100)  # its own window


def test_every_table_has_the_drift_beside_vrmse_and_the_tracks_are_drawn(store, report_all):
    folder = report_all[0]
    table = pd.read_csv(folder / "noise_resilient" / "table.csv").set_index("model")
    for model, rows in study_runs(store, "noise_resilient").groupby("model"):
        assert table.loc[model, "drift_pct_mean"] == pytest.approx(rows["drift_pct"].mean(), rel=1e-9)
    for study, column in [("noise_resilient", "| VRMSE paper | Drift (% of distance) |"),
                          ("beam_recovery", "| VRMSE paper | Drift (% of distance) |"),
                          ("window_ablation", "| VRMSE paper | Drift (% of distance) |"),
                          ("cross_validation", "| VRMSE_z paper | Drift (% of distance) |"),
                          ("beyond", "| S1 ÷ LS | S1 drift % |")]:
        assert column in (folder / study / "table.md").read_text(), study
        assert "drift_pct_mean" in pd.read_csv(folder / study / "table.csv"), study
    for figure in ["noise_resilient/fig_tracks.png", "beam_recovery/fig_tracks.png", "cross_validation/fig_tracks.png",
                   "beyond/fig_tracks_I.png", "beyond/fig_tracks_III.png"]:
        assert (folder / figure).stat().st_size > 0, figure


def test_runs_logged_before_the_drift_show_dashes():
    from dvl_deeponet.report.studies.comparison import comparison_display, comparison_table

    runs = as_read(pd.DataFrame([{"tags.model": m, "tags.variant": "I", "tags.split": "S1", "tags.window": "2",
                                  **{f"metrics.test/{k}": 0.1 for k in METRICS}} for m in ("ls", "deeponet")]))
    assert list(comparison_display(comparison_table(runs, "Table 4"))["Drift (% of distance)"]) == ["--", "--"]
    runs["metrics.test/drift_pct"] = [0.31, np.nan]  # one run with the metric, one without
    assert list(comparison_display(comparison_table(runs, "Table 4"))["Drift (% of distance)"]) == ["0.31", "--"]


# ---------------------------------------------------------------- the paper's numbers and setup, as data

PAPER_TEX = REPO.parent / "shared" / "paper" / "dvl-deeponet.tex"
# The compiled paper's table numbers (as the report titles them) -> the tables' LaTeX labels.
LABELS = {"Table 4": "tab:ls_deeponet_1", "Table 5": "tab:noise_comparison", "Table 6": "tab:partial_beam_comparison",
          "Table 8": "tab:cross_validation_results"}
ROWS = {"Classical LS": "ls", "Vanilla-CNN": "cnn", "BeamsNetV1": "beamsnet_v1", "BeamsNetV2": "beamsnet_v2",
        "ELC": "elc", "MissBeamNet": "missbeamnet", "DVL-DeepONet-I": "deeponet", "DVL-DeepONet-II": "deeponet",
        "DVL-DeepONet-III": "deeponet"}
COLUMNS = {"comparison": ["vrmse", "vmae", "r2", "vaf", "gain"],
           "Table 8": ["rmse_x", "rmse_y", "rmse_z", "improvement"]}


@pytest.fixture(scope="module")
def tex() -> str:
    if not PAPER_TEX.is_file():
        pytest.skip(f"no paper LaTeX at {PAPER_TEX}")
    return PAPER_TEX.read_text()


def latex_rows(tex: str, label: str) -> list[list[str]]:
    """The body rows of the LaTeX table with `label` as cells: comments, \\textbf and rules dropped."""
    body = tex[tex.index(rf"\label{{{label}}}"):]
    body = body[body.index(r"\midrule") + len(r"\midrule"):body.index(r"\bottomrule")]
    body = "\n".join(line for line in body.splitlines() if not line.strip().startswith("%"))
    body = re.sub(r"\\textbf\{([^}]*)\}", r"\1", body).replace(r"\midrule", "")
    return [[cell.strip() for cell in row.split("&")] for row in body.split(r"\\") if row.strip()]


def latex_values(tex: str) -> dict[tuple[str, str, str, str], float]:
    """{(table, split, row, metric): value} of Tables 4-6 and 8 as the LaTeX prints them ('--', 'N/A': none)."""
    values = {}
    for table, label in LABELS.items():
        split = "S1"
        for cells in latex_rows(tex, label):
            if table == "Table 8":
                if "Avg." in cells[0]:
                    values[table, "average", "deeponet", "improvement"] = float(cells[-1])
                    continue
                split = re.search(r"\{(S\d)\}", cells[0]).group(1) if cells[0] else split
                cells = cells[1:]
            for metric, text in zip(COLUMNS.get(table, COLUMNS["comparison"]), cells[1:], strict=True):
                if text not in ("--", "N/A"):
                    values[table, split, ROWS[cells[0]], metric] = float(text)
    return values


def test_the_paper_data_is_the_papers_latex(tex):
    from dvl_deeponet.report.paper import published

    data = published()
    assert not data.duplicated(["table", "variant", "split", "row", "window", "metric"]).any()
    stored = {(r.table, r.split, r.row, r.metric): r.value for r in data.itertuples() if r.table in LABELS}
    latex = latex_values(tex)
    assert len(latex) == 86 and latex[("Table 4", "S1", "ls", "vrmse")] == 0.129
    # Only BeamsNet's average improvement comes from the text, not from Table 8.
    assert stored.pop(("Table 8", "average", "beamsnet_v1", "improvement")) == 5
    assert "BeamsNet provides only marginal gains of 5\\% on average" in tex
    assert stored == latex
    # Fig. 5 is read off the text: best W = 10 at 0.078, 17 % below W = 2 (DVL-DeepONet-I's 0.105 of Table 4).
    fig5 = data[data["table"] == "Fig. 5"].set_index(["window", "metric"])["value"]
    best = re.search(r"best performance is achieved at \$W=(\d+)\$, yielding a VRMSE of ([\d.]+)", tex)
    assert fig5[int(best.group(1)), "vrmse"] == float(best.group(2))
    assert fig5[int(best.group(1)), "improvement_vs_w2"] == float(re.search(r"reduced by approximately (\d+)\\%",
                                                                            tex).group(1))
    assert fig5[2, "vrmse"] == latex[("Table 4", "S1", "deeponet", "vrmse")]
    # The variant each table reports is the one of its DVL-DeepONet row.
    for table, label in LABELS.items():
        names = [cells[1] if table == "Table 8" else cells[0] for cells in latex_rows(tex, label)]
        variants = {name.removeprefix("DVL-DeepONet-") for name in names if name.startswith("DVL-DeepONet-")}
        assert variants == set(data.loc[data["table"] == table, "variant"]), table


def test_the_paper_setup_is_the_papers(tex):
    from dvl_deeponet.report.paper import setup

    settings = {name: s["paper"] for name, s in setup()["settings"].items()}
    table2 = {cells[0]: cells[1] for cells in latex_rows(tex, "tab:all_configs")}
    assert float(table2["Temporal Window ($W$)"]) == settings["window"]
    assert float(table2["Epochs"]) == settings["epochs"]
    noise = re.search(r"s_\{DVL\}=([\d.]+)\\%.*b_\{DVL\}=([\d.]+).*\\sigma_\{DVL\}=([\d.]+)", tex)
    assert [float(noise.group(1)) / 100, float(noise.group(2)), float(noise.group(3))] == pytest.approx(
        [settings["noise_scale"], settings["noise_bias"], settings["noise_sigma"]])
    assert "one or two DVL beam measurements were randomly removed" in tex and "every second DVL epoch" in tex
    assert settings["outage_max_missing"] == 2 and settings["outage_every"] == 2


# ---------------------------------------------------------------- departures from the paper's setup


def test_every_learned_row_says_its_epochs_and_seeds(report_all):
    out_dir, stdout = report_all
    for study in STUDIES:
        table = pd.read_csv(out_dir / study / "table.csv")
        rows = table[table["n"].fillna(0) > 0]
        learned = rows["model"] == "deeponet"  # the fixture's only learned estimator
        assert learned.any(), study
        for setup in rows.loc[learned, "setup"]:
            assert setup == "1 epoch (paper 100); 2 seeds (protocol 5)", study  # W = 4 of Fig. 5 is its variable
        assert (rows.loc[~learned, "setup"] == "paper").all(), study  # model-based: no training, one run
        text = (out_dir / study / "table.md").read_text()
        warning = text.split("\n\n")[1]  # right under the title, above the table
        assert warning.startswith("**Not the paper's setup:** 1 epoch (paper 100); 2 seeds (protocol 5)"), study
        assert "| Setup |" in text and "Setup" in (out_dir / study / "table.tex").read_text()
        assert f"warning: {study}: runs not in the paper's setup: 1 epoch (paper 100); 2 seeds" in stdout


def runs_frame(**columns) -> pd.DataFrame:
    """Five runs of one estimator as aggregate() hands them to departures.describe: the paper's setup, 5 seeds."""
    paper = {"model": "deeponet", "variant": "I", "seed": [0, 1, 2, 3, 4], "trained": "True",
             "params.trainer/max_epochs": "100", "params.data/window": "2", "params.data/noise/scale": "0.007",
             "params.data/noise/bias": "0.001", "params.data/noise/sigma": "0.042",
             "params.data/outage/every": "2", "params.data/outage/max_missing": "2"}
    return pd.DataFrame({**paper, **columns}, index=range(5))


@pytest.mark.parametrize(("columns", "varies", "setup"), [
    ({}, (), "paper"),
    ({"params.trainer/max_epochs": ["3", "3", "3", "10", "10"], "seed": [0, 1, 0, 1, 0]}, (),
     "3, 10 epochs (paper 100); 2 seeds (protocol 5)"),
    ({"params.data/window": "6"}, (), "W = 6 (paper 2)"),
    ({"params.data/window": "6"}, ("window",), "paper"),  # the swept variable of a study
    ({"params.data/window": "4", "model": "beamsnet_v2"}, (), "paper"),  # the authors' window of a baseline
    ({"params.data/noise/sigma": "0.1", "params.data/outage/every": "3"}, (), "noise sigma = 0.1 (paper 0.042)"),
    ({"params.data/outage/every": "3", "variant": "III"}, (), "outage every = 3 (paper 2)"),
    ({"params.callbacks/early_stopping/_target_": "lightning.pytorch.callbacks.EarlyStopping"}, (), "early stopping"),
    ({"trained": "False", "model": "ls", "seed": 0, "params.trainer/max_epochs": "1"}, (), "paper"),
])
def test_departures_from_the_paper_setup(columns, varies, setup):
    from dvl_deeponet.report.departures import describe

    assert describe(runs_frame(**columns), varies) == setup


# ---------------------------------------------------------------- the registry of studies

EXPERIMENTS = REPO / "conf" / "experiment"
EXTRA_STUDY = '''
"""A study from one module: the test VRMSE of each estimator."""

import pandas as pd

from dvl_deeponet.report.aggregate import aggregate, mean_std
from dvl_deeponet.report.study import Study, Tables


def build(runs, cfg):
    numbers = aggregate(runs, ["vrmse"])
    cells = pd.DataFrame({"Estimator": numbers["estimator"], "VRMSE": [mean_std(r, "vrmse") for _, r in
                          numbers.iterrows()], "Setup": numbers["setup"]})
    return Tables(numbers, cells, ["One module, no other file touched."])


EXTRA = Study("extra", "Extra. A study the registry finds", build)
'''


def test_every_study_has_its_experiment_and_every_experiment_its_study():
    from dvl_deeponet.report.study import registry

    studies = {OmegaConf.load(path).get("study"): path.stem for path in EXPERIMENTS.glob("*.yaml")}
    assert set(registry()) == {name for name in studies if name} and all(name == studies[name] for name in registry())
    assert list(registry())[:3] == ["noise_resilient", "dvl_only", "beam_recovery"]  # the paper's order


def test_a_study_module_dropped_into_the_registry_is_reported(store, tmp_path, monkeypatch):
    from dvl_deeponet.report import studies

    (tmp_path / "extra.py").write_text(EXTRA_STUDY)
    monkeypatch.setattr(studies, "__path__", [*studies.__path__, str(tmp_path)])
    with pytest.MonkeyPatch.context() as mp:  # one LS run tagged study=extra: no training
        mp.chdir(store["tmp"])
        assert call_main(["dvl_deeponet.run", "model=ls", "study=extra", f"logger.mlflow.tracking_uri={store['uri']}",
                          f"hydra.run.dir={tmp_path}/run", f"data.root={store['akit']}",
                          f"data.cache_dir={store['tmp']}/cache", "trainer.enable_progress_bar=false",
                          *quick_drift(1)]) == 0
    code, stdout, _ = run_report(store, "study=extra", f"out_dir={tmp_path}/reports")
    assert code == 0 and "warning:" not in stdout  # LS in the paper's setup
    [run] = runs_in(store["uri"], "tags.study = 'extra'")
    table = pd.read_csv(tmp_path / "reports" / "extra" / "table.csv")
    assert table.loc[0, "vrmse_mean"] == run.data.metrics["test/vrmse"] and table.loc[0, "setup"] == "paper"
    assert "## Extra. A study the registry finds" in (tmp_path / "reports" / "extra" / "table.md").read_text()


def window_ablation_copy(store, tmp_path):
    """A copy of the study store in tmp_path (the store fixture's, {"uri": ...}), its client, and the runs of the
    window_ablation study in it, to end differently."""
    import shutil

    copy = dict(store, uri=f"sqlite:///{tmp_path}/mlflow.db")
    shutil.copyfile(store["tmp"] / "mlflow.db", tmp_path / "mlflow.db")
    client = MlflowClient(copy["uri"])
    runs = client.search_runs([client.get_experiment_by_name("dvl-deeponet").experiment_id],
                              "tags.study = 'window_ablation'")
    return copy, client, runs


def test_a_sweep_broken_off_is_said_beside_its_table(store, tmp_path):
    """A KILLED sweep (its parent run, and a job it took down) is a warning and a note, not a silent table."""
    copy, client, runs = window_ablation_copy(store, tmp_path)
    [parent] = [r for r in runs if r.data.tags.get("role") == "sweep"]
    job = next(r for r in runs if r.data.tags.get("role") != "sweep")
    for run in (parent, job):
        client.set_tag(run.info.run_id, "killed_reason", "SIGTERM")
        client.set_terminated(run.info.run_id, "KILLED")
    code, stdout, _ = run_report(copy, "study=window_ablation", f"out_dir={tmp_path}/out")
    [warned] = [line for line in stdout.splitlines() if line.startswith("warning: window_ablation: sweep ")]
    assert code == 0 and "ended KILLED (SIGTERM)" in warned and "1 KILLED" in warned, stdout
    assert f"holds its {len(runs) - 2} FINISHED runs only" in warned
    assert "Not finished: sweep" in (tmp_path / "out" / "window_ablation" / "table.md").read_text()


def test_a_report_of_a_sweep_that_finished_says_nothing_of_it(report_all):
    _, stdout = report_all
    assert "FINISHED runs only" not in stdout and "Not finished" not in stdout


def test_a_sweep_killed_before_any_job_finished_is_said_in_the_error(store, tmp_path):
    copy, client, runs = window_ablation_copy(store, tmp_path)
    for run in runs:
        client.set_terminated(run.info.run_id, "KILLED")
    code, _, stderr = run_report(copy, "study=window_ablation", f"out_dir={tmp_path}/out")
    [line] = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert code == 2 and "no FINISHED runs with tag study=window_ablation" in line, stderr
    assert "ended KILLED" in line and f"{len(runs) - 1} KILLED" in line, line
