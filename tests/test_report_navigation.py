"""The drift score in the report (report/nav.py): the Pareto front, select=vrmse|drift|both reading validation only,
a seed ensemble's drift from its members' draws, and runs logged before the score, on small fake MLflow stores."""

from __future__ import annotations

import contextlib
import io
import json

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import call_main
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from dvl_deeponet.errors import ConfigError
from dvl_deeponet.report import nav
from dvl_deeponet.report.runs import find_runs
from dvl_deeponet.report.studies import beyond, loto
from dvl_deeponet.scoring.navigation import (
    LS,
    PRED,
    TRUE,
    ensemble_draws,
    frame_vrmse,
    navigation_metrics,
    navigation_table,
    with_drift,
)

N, DRAWS = 40, 2  # epochs per trajectory (a multiple of 4: the noise patterns below sum to ~0), noise draws
# Per study, its splits: (test trajectories, validation trajectories).
SPLITS = {"loto": {"L1": ([1], [12, 13]), "L2": ([2], [13, 1])},
          "beyond": {"S1": ([4, 5], [2, 3]), "S2": ([2, 3], [1, 13])}}
NAMES = {"ls": "Classical LS", "kf": "Kalman filter", "deeponet": "Net A", "cnn_kf_aug": "Net B"}
# (model, seed) -> (sigma, bias) of its velocity error: zero-mean noise of amplitude sigma plus a bias on x and y,
# which sets the drift. Net A has the lowest validation VRMSE and drifts 3x LS; Net B is noisier and drifts less
# than LS; its two seeds' biases partly cancel, so its ensemble drifts least.
ERRORS = {("ls", 0): (0.1, 0.01), ("kf", 0): (0.06, 0.02), ("deeponet", 0): (0.03, 0.03),
          ("deeponet", 1): (0.033, 0.033), ("cnn_kf_aug", 0): (0.05, 0.006), ("cnn_kf_aug", 1): (0.055, -0.002)}


def gt(traj: int) -> np.ndarray:
    """A GT of one trajectory (data.akit.Trajectory.gt columns): 1 m/s north, 0.5 east, a slowly turning yaw."""
    t = np.arange(-1.0, N + 1.0)
    gt = np.zeros((len(t), 10))
    gt[:, 0], gt[:, 4], gt[:, 5], gt[:, 9] = t, 1.0, 0.5, 0.02 * t + 0.1 * traj
    return gt


def error(spec: tuple[float, float], seed: int, draw: int) -> np.ndarray:
    """(N, 3) errors: noise ±sigma in a pattern per seed (uncorrelated between seeds), its sign per draw, + bias."""
    sigma, bias = spec
    k = np.arange(N)
    sign = (-1.0) ** (k if seed % 2 == 0 else k // 2) * (-1.0) ** draw
    return sigma * sign[:, None] * np.ones(3) + bias * np.array([1.0, 1.0, 0.0])


def truth(traj: int) -> np.ndarray:
    """The target velocity of one trajectory's epochs (body frame)."""
    k = np.arange(N)
    return np.stack([1.0 + 0.1 * np.sin(k / 5 + traj), 0.2 * np.cos(k / 7), 0.05 * np.ones(N)], axis=1)


def run_draws(splits: tuple, model: str, seed: int, scale: dict[str, float] | None = None,
              errors: dict = ERRORS) -> pd.DataFrame:
    """The drift draws of one run (navigation.DRAW_COLUMNS, through navigation.with_drift); scale: factors of the
    test errors, 'ls' (the fold's LS reference, the same in every run) and 'own' (this run's)."""
    test, val = splits
    frames = []
    for subset, trajectories in (("val", val), ("test", test)):
        factor = scale if scale and subset == "test" else {"ls": 1.0, "own": 1.0}
        for draw in range(DRAWS):
            for traj in trajectories:
                v = truth(traj)
                ls = v + factor["ls"] * error(errors["ls", 0], 0, draw)
                pred = ls if model == "ls" else v + factor["own"] * error(errors[model, seed], seed, draw)
                frame = pd.DataFrame({"subset": subset, "draw": draw, "trajectory": traj,
                                      "t": np.arange(N, dtype=float)})
                frame[TRUE], frame[PRED], frame[LS] = v, pred, ls
                frames.append(with_drift(frame, {traj: gt(traj)}))
    return pd.concat(frames, ignore_index=True)


def vrmse(frame: pd.DataFrame) -> float:
    return frame_vrmse(frame, PRED)


def run_metrics(draws: pd.DataFrame, with_nav: bool) -> dict[str, float]:
    """What a run logs: test VRMSE overall and per trajectory, the kept validation score, the drift score."""
    first = draws[draws["draw"] == 0]
    test, val = first[first["subset"] == "test"], first[first["subset"] == "val"]
    metrics = {"test/vrmse": vrmse(test), "val/vrmse_best": vrmse(val), "test/drift_pct": 1.0,
               **{f"test/T{i}/vrmse": vrmse(rows) for i, rows in test.groupby("trajectory")}}
    return metrics | (navigation_metrics(navigation_table(draws), draws) if with_nav else {})


def log_run(client: MlflowClient, experiment: str, tags: dict, params: dict, metrics: dict, draws: pd.DataFrame,
            with_nav: bool, folder) -> None:
    """One FINISHED run with its metrics and artifacts (predictions of draw 0; drift draws with_nav)."""
    run = client.create_run(experiment, tags=tags)
    for key, value in params.items():
        client.log_param(run.info.run_id, key, value)
    client.log_batch(run.info.run_id, metrics=[mlflow.entities.Metric(k, float(v), 0, 0) for k, v in metrics.items()])
    folder = folder / run.info.run_id
    folder.mkdir(parents=True)
    first = draws[draws["draw"] == 0]
    for subset in ("test", "val"):
        first[first["subset"] == subset][["trajectory", "t", *TRUE, *PRED]].to_csv(
            folder / f"{subset}_predictions.csv", index=False)
    if with_nav:
        draws.to_csv(folder / "drift_draws.csv.gz", index=False)
    for path in folder.iterdir():
        client.log_artifact(run.info.run_id, str(path))
    client.set_terminated(run.info.run_id, "FINISHED")


def fake_experiment(client: MlflowClient, root, name: str, rng: np.random.Generator | None = None,
                    errors: dict | None = None, with_nav=lambda model: True) -> None:
    """An experiment `name` of LS, the Kalman filter (seed 0) and two learned estimators (seeds 0, 1) on two folds of
    the LOTO study and two splits of the beyond study; rng: every test metric and the test errors of the draws (the
    runs' own and LS's) scaled by random factors; errors: ERRORS overridden; with_nav(model): whether its runs logged
    the drift score."""
    experiment = client.create_experiment(name, artifact_location=(root / name).as_uri())
    specs = ERRORS | (errors or {})
    for study, split, lists in [(study, split, lists) for study, splits in SPLITS.items()
                                for split, lists in splits.items()]:
        ls_scale = rng.uniform(0.3, 3.0) if rng else 1.0
        for model, seed in ERRORS:
            scale = {"ls": ls_scale, "own": rng.uniform(0.3, 3.0) if rng else 1.0}
            draws = run_draws(lists, model, seed, scale, specs)
            metrics = run_metrics(draws, with_nav(model))
            if rng:
                metrics = {k: v * rng.uniform(0.3, 3.0) if k.startswith("test/") else v for k, v in metrics.items()}
            tags = {"study": study, "model": model, "variant": "I", "split": split, "window": "2", "seed": str(seed),
                    "trained": str(model not in ("ls", "kf")), "display": NAMES[model], "sweep_id": "fake"}
            log_run(client, experiment, tags, {"split/test": json.dumps(lists[0])}, metrics, draws,
                    with_nav(model), root / "files")


@contextlib.contextmanager
def reading(store: tuple[str, str], select: str = "vrmse"):
    """The report's config for the experiment of a store (uri, experiment) and the select rule, MLflow's tracking URI
    set to the store meanwhile."""
    uri, experiment = store
    previous = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(uri)
    try:
        yield OmegaConf.create({"experiment_name": experiment, "tracking_uri": uri, "sweep": "all", "select": select})
    finally:
        mlflow.set_tracking_uri(previous)


def report_table(store: tuple[str, str], study: str, select: str) -> pd.DataFrame:
    """The study's numbers table (loto_table / beyond_table) of the store's experiment under select."""
    with reading(store, select) as cfg:
        runs = find_runs(study, cfg)
        return (loto.loto_table if study == "loto" else beyond.beyond_table)(runs, cfg)[0]


def picked(table: pd.DataFrame) -> set[str]:
    """The estimators the table marks picked."""
    return set(table.loc[table["picked"].fillna(False).astype(bool), "estimator"])


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> dict[str, tuple[str, str]]:
    """One store (one SQLite database: its set-up is most of the time), an experiment per case: base; the same with
    every test score scaled at random; Net B drifting more than LS on validation; runs logged before the drift
    score; and only LS and the filter with it. name -> (uri, experiment)."""
    root = tmp_path_factory.mktemp("navigation")
    uri = f"sqlite:///{root}/mlflow.db"
    client = MlflowClient(uri)
    cases = {"base": {}, "test_scaled": {"rng": np.random.default_rng(7)},
             "b_drifts": {"errors": {("cnn_kf_aug", 0): (0.05, 0.03), ("cnn_kf_aug", 1): (0.055, 0.03)}},
             "old": {"with_nav": lambda model: False}, "mixed": {"with_nav": lambda model: model in ("ls", "kf")}}
    for name, kwargs in cases.items():
        fake_experiment(client, root, name, **kwargs)
    return {name: (uri, name) for name in cases}


# ---------------------------------------------------------------- the Pareto front


def test_the_pareto_front_is_the_points_no_other_beats_on_both():
    x = [1.0, 2.0, 5.0, 3.0, 2.0, np.nan, 0.5, 6.0, 2.0]
    y = [5.0, 2.0, 1.0, 3.0, 4.0, 0.1, np.nan, 1.0, 2.0]
    # (3, 3), (2, 4) and (6, 1) lose to (2, 2) or (5, 1); a tie (2, 2) twice: neither beats the other;
    # a point without both values is never on the front and beats none.
    assert list(nav.pareto_front(x, y)) == [True, True, True, False, False, False, False, False, True]
    assert list(nav.pareto_front([1.0], [1.0])) == [True] and not nav.pareto_front([], []).size


# ---------------------------------------------------------------- the validation pick


def scores(**columns) -> pd.DataFrame:
    """Validation means of hand-made estimators, as nav.pick takes them."""
    frame = pd.DataFrame(columns, index=["ls", "a", "b", "c"][:len(next(iter(columns.values())))])
    return frame.rename(columns=lambda c: f"val_{c}_mean" if c == "vrmse" else f"val_nav_{c}_mean")


def test_each_select_rule_on_hand_made_scores():
    frame = scores(vrmse=[0.17, 0.06, 0.09, 0.08], drift_ratio=[1.0, 3.0, 0.5, 0.9],
                   drift_final_m=[1.0000009, 3.0, 0.5, 1.2], ls_drift_final_m=[1.0, 1.0, 1.0, 1.0])
    assert nav.pick(frame, "vrmse") == ("a", "")
    assert nav.pick(frame, "drift") == ("b", "")
    assert nav.pick(frame, "both") == ("b", "")  # c is lower on VRMSE but drifts 1.2 m against LS's 1.0
    # LS's own drift is LS's up to float32 rounding: it qualifies, and wins once the others drift more.
    assert nav.pick(frame.assign(val_nav_drift_final_m_mean=[1.0000009, 3.0, 1.5, 1.2]), "both") == ("ls", "")
    chosen, why = nav.pick(frame.assign(val_nav_drift_final_m_mean=[1.1, 3.0, 1.5, 1.2]), "both")
    assert chosen is None and "no estimator drifts at most as far as full-beam LS" in why
    old = frame.assign(**{c: np.nan for c in frame if "nav" in c})  # runs logged before the drift score
    assert nav.pick(old, "vrmse") == ("a", "")
    for rule in ("drift", "both"):
        chosen, why = nav.pick(old, rule)
        assert chosen is None and "no estimator has a validation drift score" in why


def test_select_calibrated_refuses_a_covariance_off_on_validation_then_picks_as_both():
    frame = scores(vrmse=[0.17, 0.06, 0.09, 0.08], drift_ratio=[1.0, 0.8, 0.5, 0.9],
                   drift_final_m=[1.0, 0.8, 0.5, 0.9], ls_drift_final_m=[1.0, 1.0, 1.0, 1.0])
    assert nav.pick(frame, "both") == ("a", "")
    # a covers 85 % of validation epochs by its 95.4 % ellipsoid: refused; c (91 %) is within 5 points
    covered = frame.assign(val_coverage_95_held_out_mean=[95.0, 85.0, 99.0, 91.0])
    assert nav.pick(covered, "calibrated") == ("c", "")
    assert nav.pick(covered.assign(val_coverage_95_held_out_mean=[95.0, 85.0, 99.0, 90.0]), "calibrated") == ("b", "")
    chosen, why = nav.pick(frame.assign(val_coverage_95_held_out_mean=np.nan), "calibrated")
    assert chosen is None and "no estimator has a covariance scored on validation" in why


def test_a_bad_select_is_one_error_naming_the_option(tmp_path):
    with pytest.raises(ConfigError, match=r"^select=best: expected one of vrmse, drift, both, calibrated$"):
        nav.select_rule(OmegaConf.create({"select": "best"}))
    assert nav.select_rule(OmegaConf.create({})) == "vrmse"  # a config without the key: today's rule
    from dvl_deeponet.report import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = call_main(["dvl_deeponet.report", "select=best", f"tracking_uri=sqlite:///{tmp_path}/none.db",
                          f"out_dir={tmp_path}/out"], main)
    errors = [line for line in err.getvalue().splitlines() if line.startswith("error:")]
    assert code == 2 and errors == ["error: select=best: expected one of vrmse, drift, both, calibrated"]
    assert not (tmp_path / "out").exists() and not (tmp_path / "none.db").exists()  # checked before anything


@pytest.mark.parametrize("study", list(SPLITS))
def test_the_picks_read_validation_only(stores, study):
    expected = {"vrmse": {"Net A ensemble (2)"}, "drift": {"Net B ensemble (2)"}, "both": {"Net B ensemble (2)"}}
    for rule, names in expected.items():
        base = report_table(stores["base"], study, rule)
        assert picked(base) == names, rule
        # Every test metric and every test row of the draws scaled at random: the same pick.
        scaled = report_table(stores["test_scaled"], study, rule)
        assert picked(scaled) == names, rule
        tests = ["vrmse_mean", "nav_drift_ratio_mean", "nav_vrmse_mean"]
        assert not np.allclose(scaled[tests].to_numpy(dtype=float), base[tests].to_numpy(dtype=float),
                               equal_nan=True)  # the test scores did change
    # Net B now drifts more than LS on validation (and so its ensemble): select=both falls back to LS, the only
    # estimator at most as far as LS; vrmse, which reads no drift, stays.
    assert picked(report_table(stores["b_drifts"], study, "both")) == {"Classical LS"}
    assert picked(report_table(stores["b_drifts"], study, "vrmse")) == expected["vrmse"]


def test_the_tracks_figures_learned_pick_follows_select(stores):
    from dvl_deeponet.report.tracks import validation_pick

    for rule, name in {"vrmse": "Net A", "drift": "Net B", "both": "Net B"}.items():
        for case in ("base", "test_scaled"):  # test scores scaled at random: the same pick
            with reading(stores[case], rule) as cfg:
                chosen, runs = validation_pick(find_runs("beyond", cfg), cfg)
            assert chosen == name and set(runs["tags.seed"]) == {"0", "1"}, (rule, case)
    with reading(stores["b_drifts"], "both") as cfg:
        assert validation_pick(find_runs("beyond", cfg), cfg) is None  # no learned estimator drifts at most as LS


def test_the_notes_say_the_rule_and_the_picks_drift(stores):
    with reading(stores["base"], "both") as cfg:
        tables = loto.build(find_runs("loto", cfg), cfg)
    text = "\n".join(tables.notes)
    assert "The pick (select=both): the lowest mean validation VRMSE among the estimators whose mean validation " \
           "drift (m) is at most that of full-beam LS" in text
    line = next(n for n in tables.notes if n.startswith("Scenario I, chosen on validation: Net B ensemble (2) "))
    assert "(mean validation VRMSE over the folds" in line and "× LS (" in line and "its test drift" in line
    assert "Scenario I, Pareto front of test VRMSE ÷ LS and drift ÷ LS" in text
    assert tables.figures["fig_loto_pareto.png"] is not None and "fig_loto_pareto.png: per scenario" in text
    assert "under variant III" in text and "defined there although LS" in text
    validation = tables.more[0][1].set_index("Estimator")
    assert validation.loc["Classical LS", "Val drift ÷ LS"] == "1.00"


# ---------------------------------------------------------------- a seed ensemble's drift


def test_an_ensembles_drift_from_its_members_draws_is_the_drift_of_their_mean_prediction():
    splits = SPLITS["beyond"]["S1"]
    members = [run_draws(splits, "deeponet", seed) for seed in (0, 1)]
    mean = members[0].drop(columns=["drift_n", "drift_e"]).copy()
    mean[PRED] = (members[0][PRED].to_numpy() + members[1][PRED].to_numpy()) / 2
    direct = pd.concat([with_drift(rows, {i: gt(i) for i in range(1, 14)}) for _, rows in
                        mean.groupby(["subset", "draw"], sort=False)])  # with_drift takes one subset and draw
    ensemble = ensemble_draws(members)
    pd.testing.assert_frame_equal(navigation_table(ensemble), navigation_table(direct), rtol=1e-10)
    assert navigation_metrics(navigation_table(ensemble), ensemble) == pytest.approx(
        navigation_metrics(navigation_table(direct), direct), rel=1e-10)
    with pytest.raises(ValueError, match="differ"):  # other noise: no ensemble
        ensemble_draws([members[0], run_draws(splits, "deeponet", 1, {"ls": 2.0, "own": 1.0})])


def test_the_reports_ensemble_rows_carry_that_drift(stores):
    table = report_table(stores["base"], "beyond", "vrmse").set_index(["estimator", "split"])
    for model, name in [("deeponet", "Net A"), ("cnn_kf_aug", "Net B")]:
        row = table.loc[(f"{name} ensemble (2)", "S1")]
        draws = ensemble_draws([run_draws(SPLITS["beyond"]["S1"], model, seed) for seed in (0, 1)])
        direct = navigation_metrics(navigation_table(draws), draws)
        for column, metric in nav.NAV_COLUMNS.items():  # every nav column, test and validation
            assert row[f"{column}_mean"] == pytest.approx(direct[metric.removeprefix("metrics.")], rel=1e-5), column
    # Net B's seeds' biases partly cancel: its mean prediction drifts less than its seeds do on average.
    assert table.loc[("Net B ensemble (2)", "S1"), "nav_drift_final_m_mean"] < 0.7 * table.loc[
        ("Net B", "S1"), "nav_drift_final_m_mean"]


# ---------------------------------------------------------------- runs logged before the drift score


def test_runs_without_the_drift_score_show_dashes(stores):
    for select in ("vrmse", "both"):
        with reading(stores["old"], select) as cfg:
            tables = loto.build(find_runs("loto", cfg), cfg)
        for column in loto.NAV_CELLS:
            assert set(tables.cells[column]) == {"--"}, column
        validation = tables.more[0][1]
        assert set(validation["Val drift ÷ LS"]) == set(validation["Val drift m (LS m)"]) == {"--"}
        assert tables.figures["fig_loto_pareto.png"] is None  # no point to draw
        assert picked(tables.numbers) == ({"Net A ensemble (2)"} if select == "vrmse" else set())
    assert any("no pick on validation (select=both): no estimator has a validation drift score" in n
               for n in tables.notes)
    table = report_table(stores["old"], "beyond", "vrmse")
    cells, validation = beyond.beyond_display(table)
    assert set(cells["S1 drift ÷ LS"]) == set(cells["Worst drift ÷ LS"]) == set(cells["Final drift (m)"]) == {"--"}
    assert set(validation["Val drift ÷ LS"]) == {"--"}
    assert beyond.beyond_points(table)[["x", "y"]].isna().any(axis=1).all()


def test_a_mix_of_old_and_new_runs_scores_only_the_new(stores):
    with reading(stores["mixed"], "both") as cfg:
        tables = loto.build(find_runs("loto", cfg), cfg)
    cells = tables.cells.set_index("Estimator")
    assert cells.loc["Classical LS", "Drift ÷ LS"] == "1.00" and cells.loc["Net A", "Drift ÷ LS"] == "--"
    assert cells.loc["Net A ensemble (2)", "Drift ÷ LS"] == "--"  # members without draws: no ensemble drift
    assert picked(tables.numbers) == {"Classical LS"}  # KF drifts more than LS; the nets have no drift score
    assert tables.figures["fig_loto_pareto.png"] is not None  # LS and KF are points
