"""From trained run to the vehicle: TrainedEstimator, StreamingEstimator, the predict CLI and the exports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from conftest import copy_store, subset
from mlflow.tracking import MlflowClient

from dvl_deeponet import predict
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.export import main as export_main
from dvl_deeponet.inference.export import ExportError, export, onnx_session, run_onnx
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.scoring.predictions import COV

TEST_TRAJECTORIES = (4, 5)  # split S1
MASKS = ["mask_beam1", "mask_beam2", "mask_beam3", "mask_beam4"]  # 1/0, not the model input's beam1..4 (m/s)
COLUMNS = ["trajectory", "t", "v_true_x", "v_true_y", "v_true_z", "v_pred_x", "v_pred_y", "v_pred_z", *MASKS]
V_PRED = ["v_pred_x", "v_pred_y", "v_pred_z"]
RUNS = ("I", "III", "ls")  # of the canonical store
# One epoch alone and inside a batch of 400 go through different BLAS/oneDNN kernels, and the stream's u_k is the
# mean of the raw samples (the data module's a difference of cumulative sums): a few float32 ulps. What is equal bit
# for bit (the batch builder's part) tests/test_batch.py pins.
STREAM_TOL = dict(rtol=1e-6, atol=1e-6)


@pytest.fixture(scope="module")
def store(canonical_store):
    """Three 1-epoch runs on S1 (DeepONet-I, DeepONet-III, LS) of the canonical store, which the tests here read
    (the export's into a copy): (uri, {name: run id}, dir)."""
    return subset(canonical_store, RUNS)


@pytest.fixture(scope="module")
def trained(store):
    uri, runs, _ = store
    return {name: TrainedEstimator.from_run(run_id, uri) for name, run_id in runs.items()}


@pytest.fixture(scope="module")
def trajectories(akit_root, parse_cache):
    return {i: load_trajectory(akit_root, i, parse_cache) for i in TEST_TRAJECTORIES}


def run_test_predictions(store, name: str) -> pd.DataFrame:
    uri, runs, _ = store
    return pd.read_csv(mlflow.artifacts.download_artifacts(run_id=runs[name], artifact_path="test_predictions.csv",
                                                           tracking_uri=uri))


@pytest.mark.parametrize("name", list(RUNS))
def test_predict_trajectory_reproduces_the_runs_test_predictions(store, trained, trajectories, name):
    model = trained[name]
    reference = run_test_predictions(store, name)
    for i, traj in trajectories.items():
        frame = model.predict_trajectory(traj)
        assert list(frame.columns) == COLUMNS + (COV if model.reports_covariance else [])  # LS: its covariance
        assert len(frame) == len(traj.t) == 400  # every DVL epoch, the padded first W-1 ones too
        assert np.isfinite(frame[V_PRED].to_numpy()).all()
        scored = frame.iloc[model.eval_from:].reset_index(drop=True)
        ref = reference[reference.trajectory == i].reset_index(drop=True)
        assert len(scored) == len(ref)
        np.testing.assert_allclose(scored.t, ref.t, atol=1e-4)  # the CSV holds t as float32
        # the CSV holds float32 values printed to their shortest repr: equal up to that rounding
        np.testing.assert_allclose(scored[V_PRED], ref[V_PRED], rtol=0, atol=1e-6)
        np.testing.assert_allclose(scored[["v_true_x", "v_true_y", "v_true_z"]],
                                   ref[["v_true_x", "v_true_y", "v_true_z"]], rtol=0, atol=1e-6)
        assert (scored[MASKS].to_numpy() == ref[MASKS].to_numpy()).all()
        if model.reports_covariance:  # float32 covariances of ~1e-3 (m/s)^2, printed to their shortest repr
            np.testing.assert_allclose(scored[COV], ref[COV], rtol=1e-6, atol=1e-9)
    if name == "III":
        assert (frame[MASKS].sum(axis=1) < 4).any()  # outages as in the run


@pytest.mark.parametrize("name", list(RUNS))
def test_stream_gives_the_batch_predictions(trained, trajectories, name):
    model = trained[name]
    traj = trajectories[4]
    batch = model.predict_trajectory(traj)[V_PRED].to_numpy()
    stream = model.stream()
    streamed = np.array([stream.step(t, beams, imu) for t, beams, imu in model.replay(traj)])
    assert streamed.shape == batch.shape
    np.testing.assert_allclose(streamed, batch, **STREAM_TOL)
    stream.reset()  # a reset stream starts over: the same first epoch, padded again
    np.testing.assert_allclose(stream.step(*next(model.replay(traj))), batch[0], **STREAM_TOL)


def test_stream_treats_nan_beams_as_missing(trained, trajectories):
    model = trained["III"]
    feed = list(model.replay(trajectories[4]))[:3]
    t, beams, imu = feed[2]
    beams = beams.copy()
    beams[1] = np.nan
    ref = model.stream()
    for epoch in feed[:2]:
        ref.step(*epoch)
    v_nan = ref.step(t, beams, imu)
    explicit = model.stream()
    for epoch in feed[:2]:
        explicit.step(*epoch)
    garbage = np.where(np.isfinite(beams), beams, 123.0)  # masked out: its value must not matter (y^p = M y)
    v_mask = explicit.step(t, garbage, imu, mask=np.isfinite(beams).astype(float))
    assert np.isfinite(v_nan).all() and v_nan.shape == (3,)
    np.testing.assert_array_equal(v_nan, v_mask)


def test_stream_rejects_bad_epochs(trained, trajectories):
    model = trained["I"]
    t, beams, imu = next(model.replay(trajectories[4]))
    stream = model.stream()
    with pytest.raises(ValueError, match="beams: expected 4 values"):
        stream.step(t, beams[:3], imu)
    with pytest.raises(ValueError, match="needs the IMU"):
        stream.step(t, beams, np.empty((0, 6)))
    stream.step(t, beams, imu)
    with pytest.raises(ValueError, match="expected a time after"):
        stream.step(t, beams, imu)


def test_from_run_with_a_missing_run_id(store):
    uri, _, _ = store
    with pytest.raises(ConfigError, match="run_id=0123456789abcdef: no such MLflow run in sqlite:"):
        TrainedEstimator.from_run("0123456789abcdef", uri)
    with pytest.raises(ConfigError, match="no MLflow store there"):
        TrainedEstimator.from_run("0123456789abcdef", f"sqlite:///{Path(uri[10:]).parent}/missing.db")


@pytest.fixture(scope="module")
def second_seed(canonical_store):
    """The run id of DeepONet-I with seed 1 in the same store: a seed ensemble with runs['I']."""
    return canonical_store[1]["I-seed1"]


def test_seed_ensemble_is_the_mean_of_its_members(store, trained, trajectories, second_seed, akit_root, parse_cache,
                                                  tmp_path, capsys, monkeypatch):
    uri, runs, _ = store
    ensemble = TrainedEstimator.from_runs([runs["I"], second_seed], uri)
    alone = TrainedEstimator.from_run(second_seed, uri)
    traj = trajectories[4]
    members = [trained["I"].predict_trajectory(traj), alone.predict_trajectory(traj)]
    assert not np.allclose(members[0][V_PRED], members[1][V_PRED])  # two seeds, two estimators
    frame = ensemble.predict_trajectory(traj)
    np.testing.assert_allclose(frame[V_PRED], (members[0][V_PRED] + members[1][V_PRED]) / 2, rtol=1e-6, atol=1e-7)
    stream = ensemble.stream()
    for k, (t, beams, imu) in enumerate(ensemble.replay(traj)):
        v_hat = stream.step(t, beams, imu)
        if k == 30:
            break
    np.testing.assert_allclose(v_hat, frame.loc[30, V_PRED].to_numpy(dtype=float), **STREAM_TOL)
    with pytest.raises(ConfigError, match=f"run_id={runs['III']}: cannot join an ensemble .*differ only in the seed"):
        TrainedEstimator.from_runs([runs["I"], runs["III"]], uri)
    monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    output = tmp_path / "ensemble.csv"
    code = predict.main([f"run_id={runs['I']},{second_seed}", f"tracking_uri={uri}", f"output={output}",
                         f"input={akit_folder(tmp_path, akit_root, (4,))}", f"cache_dir={parse_cache}"])
    assert code == 0 and "(ensemble)" in capsys.readouterr().out
    np.testing.assert_allclose(pd.read_csv(output)[V_PRED], frame[V_PRED], rtol=0, atol=2e-6)


def test_from_checkpoint_beside_its_config_and_in_the_hydra_folder(store, trained, trajectories, tmp_path):
    uri, runs, tmp = store
    expected = trained["I"].predict_trajectory(trajectories[5])
    # 1. the MLflow artifacts downloaded into one folder: config.yaml beside the checkpoint
    folder = Path(mlflow.artifacts.download_artifacts(run_id=runs["I"], dst_path=str(tmp_path), tracking_uri=uri))
    [ckpt] = (folder / "checkpoints").glob("best-*.ckpt")
    (folder / "checkpoints" / "config.yaml").write_text((folder / "config.yaml").read_text())
    pd.testing.assert_frame_equal(TrainedEstimator.from_checkpoint(ckpt).predict_trajectory(trajectories[5]),
                                  expected)
    # 2. the Hydra output folder of the run: checkpoints/best-*.ckpt and .hydra/config.yaml
    [hydra_ckpt] = (tmp / "I" / "checkpoints").glob("best-*.ckpt")
    pd.testing.assert_frame_equal(TrainedEstimator.from_checkpoint(hydra_ckpt).predict_trajectory(trajectories[5]),
                                  expected)
    lonely = tmp_path / "alone" / "checkpoints" / "best-epoch=0.ckpt"  # no config beside it, no .hydra above
    lonely.parent.mkdir(parents=True)
    lonely.write_bytes(ckpt.read_bytes())
    with pytest.raises(ConfigError, match="no config found"):
        TrainedEstimator.from_checkpoint(lonely)
    with pytest.raises(ConfigError, match="no such checkpoint file"):
        TrainedEstimator.from_checkpoint(tmp_path / "missing.ckpt")
    with pytest.raises(ConfigError, match="does not match model=ls of its config"):
        TrainedEstimator.from_checkpoint(ckpt, config_of(store, "ls", tmp_path))


def config_of(store, name: str, tmp_path: Path) -> Path:
    uri, runs, _ = store
    return Path(mlflow.artifacts.download_artifacts(run_id=runs[name], artifact_path="config.yaml",
                                                    dst_path=str(tmp_path / name), tracking_uri=uri))


def exported_outputs(model: TrainedEstimator, paths, traj) -> tuple[np.ndarray, np.ndarray]:
    """TorchScript and ONNX Runtime outputs over a whole trajectory, fed the stream's raw windows."""
    scripted = torch.jit.load(str(paths["torchscript"]))
    session = onnx_session(paths["onnx"])
    stream = model.stream()
    ts, ort = [], []
    for epoch in model.replay(traj):
        x = stream.push(*epoch)
        with torch.inference_mode():
            ts.append(scripted(*(torch.from_numpy(x[k]) for k in ("beams", "mask", "imu", "t", "imu_raw")))[0].numpy())
        ort.append(run_onnx(session, x)[0])
    return np.array(ts), np.array(ort)


def test_export_cli_logs_files_that_agree_with_the_framework(store, trained, trajectories, tmp_path, monkeypatch,
                                                             tmp_path_factory):
    uri, runs, _ = copy_store(store, tmp_path_factory.mktemp("exported"))  # the export logs into the run
    monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    assert export_main([f"run_id={runs['I']}", f"tracking_uri={uri}", f"out={tmp_path}"]) == 0
    logged = {a.path for a in MlflowClient(uri).list_artifacts(runs["I"], "exported")}
    assert logged == {"exported/model.pt", "exported/model.onnx", "exported/signature.json"}
    paths = {"torchscript": tmp_path / "model.pt", "onnx": tmp_path / "model.onnx"}
    signature = json.loads((tmp_path / "signature.json").read_text())
    assert signature["run_id"] == runs["I"] and signature["inputs"]["beams"]["shape"] == [1, 2, 4]
    model = trained["I"]
    batch = model.predict_trajectory(trajectories[4])[V_PRED].to_numpy()
    ts, ort = exported_outputs(model, paths, trajectories[4])
    np.testing.assert_allclose(ts, batch, rtol=0, atol=1e-5)
    np.testing.assert_allclose(ort, batch, rtol=0, atol=1e-5)


def test_export_with_missing_beams_agrees_with_the_framework(trained, trajectories, tmp_path):
    model = trained["III"]
    paths = export(model, tmp_path)
    batch = model.predict_trajectory(trajectories[5])
    assert (batch[MASKS].sum(axis=1) < 4).any()
    ts, ort = exported_outputs(model, paths, trajectories[5])
    np.testing.assert_allclose(ts, batch[V_PRED].to_numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(ort, batch[V_PRED].to_numpy(), rtol=0, atol=1e-5)


def test_least_squares_has_no_onnx_export_but_a_torchscript_one(trained, trajectories, tmp_path):
    model = trained["ls"]
    with pytest.raises(ExportError, match=r"model=ls: cannot be exported to onnx: it uses aten\..*no ONNX operator"):
        export(model, tmp_path / "both")
    assert not list((tmp_path / "both").glob("model.*"))  # no half export left behind
    paths = export(model, tmp_path / "ts", formats=("torchscript",))
    scripted = torch.jit.load(str(paths["torchscript"]))
    stream, out = model.stream(), []
    for epoch in model.replay(trajectories[4]):
        x = stream.push(*epoch)
        v, _ = scripted(*(torch.from_numpy(x[k]) for k in ("beams", "mask", "imu", "t", "imu_raw")))  # v, covariance
        out.append(v[0].numpy())
    np.testing.assert_allclose(np.array(out), model.predict_trajectory(trajectories[4])[V_PRED], rtol=0, atol=1e-5)


def akit_folder(tmp_path: Path, akit_root: Path, ids) -> Path:
    """A folder in the A-KIT layout holding links to some real trajectories."""
    folder = tmp_path / "input"
    folder.mkdir()
    for i in ids:
        (folder / f"Trajectory{i}").symlink_to(akit_root / f"Trajectory{i}")
    return folder


def test_predict_cli_end_to_end(store, akit_root, parse_cache, tmp_path, capsys, monkeypatch):
    uri, runs, _ = store
    monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    output = tmp_path / "out" / "pred.csv"
    folder = akit_folder(tmp_path, akit_root, (5, 4))
    code = predict.main([f"run_id={runs['III']}", f"tracking_uri={uri}", f"input={folder}", f"output={output}",
                         f"cache_dir={parse_cache}"])
    out = capsys.readouterr().out
    assert code == 0
    frame = pd.read_csv(output)
    assert list(frame.columns) == COLUMNS and len(frame) == 2 * 400
    assert list(frame.trajectory.unique()) == [4, 5]  # numeric order
    for line in ("T4 ", "T5 ", "all "):
        assert line in out
    assert "VRMSE / VMAE" in out and "k >= 19" in out
    ref = run_test_predictions(store, "III")
    scored = frame[frame.groupby("trajectory").cumcount() >= 19].reset_index(drop=True)
    np.testing.assert_allclose(scored[V_PRED], ref[V_PRED], rtol=0, atol=2e-6)  # both CSVs round float32
    lines = out.strip().splitlines()
    overall = next(line for line in lines if line.startswith("all ")).split()  # all  test  762  vrmse  vmae
    assert overall[:3] == ["all", "test", "762"]  # S1's test trajectories only
    vrmse = MlflowClient(uri).get_run(runs["III"]).data.metrics["test/vrmse"]
    assert float(overall[3]) == pytest.approx(vrmse, abs=1e-4)  # the overall score is the run's test score
    assert lines[-2].startswith("role: the trajectory's part in the run's split S1 (train: trained on")


def test_predict_says_each_trajectorys_role_in_the_run(store, akit_root, parse_cache, tmp_path, capsys):
    """Trajectories the run trained (1) and validated (2) on are scored too, and said to be (split S1)."""
    uri, runs, _ = store
    code = predict.main([f"run_id={runs['ls']}", f"tracking_uri={uri}", f"output={tmp_path}/pred.csv",
                         f"input={akit_folder(tmp_path, akit_root, (4, 2, 1))}", f"cache_dir={parse_cache}"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["role", "epochs"])
    table = {row.split()[0]: row.split()[1] for row in lines[header + 1:header + 5]}
    assert table == {"T1": "train", "T2": "val", "T4": "test", "all": "mixed"}
    assert lines[-1] == "scores on train and val trajectories are not test scores"


def test_predict_cli_errors_are_one_line(store, akit_root, tmp_path, capsys, monkeypatch):
    uri, runs, _ = store
    monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    good = akit_folder(tmp_path, akit_root, (4,))
    bad = tmp_path / "bad" / "Trajectory4"
    bad.mkdir(parents=True)
    for f in (akit_root / "Trajectory4").iterdir():
        (bad / f.name).symlink_to(f)
    (bad / "DVL_trajectory4.csv").unlink()
    (bad / "DVL_trajectory4.csv").write_text("Time [s],DVL X [m/s],DVL Y [m/s],DVL Z [m/s]\n0,1,2,3\n1,x,2,3\n")
    cases = {
        "no such MLflow run": ["run_id=0123456789abcdef", f"tracking_uri={uri}", f"input={good}", "output=o.csv"],
        "no such folder": [f"run_id={runs['I']}", f"tracking_uri={uri}", f"input={tmp_path}/nope", "output=o.csv"],
        "row 3, column 'DVL X [m/s]'": [f"run_id={runs['I']}", f"tracking_uri={uri}", f"input={bad.parent}",
                                        "output=o.csv"],
        "holds no TrajectoryN folder": [f"run_id={runs['I']}", f"tracking_uri={uri}", f"input={bad}",
                                        "output=o.csv"],
        "give exactly one of run_id": [f"input={good}", "output=o.csv"],
        "expected key=value": [f"run_id={runs['I']}", "--input", str(good)],
    }
    for message, argv in cases.items():
        assert predict.main(argv) == 2, message
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], (message, err)
    assert not Path("o.csv").exists()


def test_predict_module_exits_2_on_bad_input(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dvl_deeponet.predict", "run_id=abc", f"input={tmp_path}/nope",
                           f"output={tmp_path}/o.csv"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"error: input={tmp_path}/nope: no such folder "
                                                "(expected TrajectoryN folders in the A-KIT layout)"]
