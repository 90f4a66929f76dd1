"""One batch builder (data/batch.py): the same epochs of a real A-KIT trajectory through the data module, a
trajectory's and a model-input table's predictions, the stream and the export wrapper give bit-identical
batches and bit-identical velocities.

The estimators have their initial weights (no training: cheap) and the data module's fitted normalizer. Each
path is run at the vehicle's batch size 1 where it is compared with the stream: one epoch alone and inside a
batch of 400 go through different BLAS/oneDNN kernels, which is not the batch's doing.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

from dvl_deeponet import conf
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.batch import BatchBuilder, branch_dim, elapsed, measured
from dvl_deeponet.data.inputs import Normalizer
from dvl_deeponet.inference.export import ExportedEstimator, as_tensors
from dvl_deeponet.inference.loading import TrainedEstimator, resolved
from dvl_deeponet.models.build import build_estimator, instantiate_checked
from dvl_deeponet.scoring.predictions import PRED

TRAJECTORY = 2  # a test trajectory of split S2
CASES = {  # every variant; BeamsNetV1 reads the raw IMU window, variant III has outages
    "deeponet-III": ["model=deeponet", "variant=III"],
    "cnn-II": ["model=cnn", "variant=II"],
    "beamsnet_v1-I": ["model=beamsnet_v1", "variant=I"],
}
STREAM_EPOCHS = 120  # the padded first window, outages and enough history: the stream is the slow path
KEYS = ("branch", "tau", "beams", "mask", "imu", "imu_raw", "y")


def same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Equal dtype, shape and value (torch.equal: a masked beam may be 0.0 or -0.0, which an estimator cannot tell)."""
    return a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)


@pytest.fixture(scope="module", params=list(CASES))
def case(request, akit_root, parse_cache):
    """(data module set up on S2, TrainedEstimator of initial weights and its normalizer, trajectory 2, its
    predict_trajectory velocities at batch size 1)."""
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module=conf.CONFIG_MODULE, version_base="1.3"):
        cfg = compose("config", overrides=[f"data.root={akit_root}", f"data.cache_dir={parse_cache}", "split=S2",
                                           "data.window=5", *CASES[request.param]])
    GlobalHydra.instance().clear()
    torch.set_num_threads(1)  # as the runs and the vehicle: one epoch at a time on one thread
    datamodule = instantiate_checked(cfg.data, "data", seed=0, _convert_="all")
    datamodule.setup()
    torch.manual_seed(0)
    trained = TrainedEstimator(build_estimator(cfg), datamodule.normalizer, resolved(cfg))
    traj = load_trajectory(akit_root, TRAJECTORY, parse_cache)
    return datamodule, trained, traj, trained.predict_trajectory(traj, batch_size=1)[PRED].to_numpy()


def test_the_data_module_and_a_trajectory_build_the_same_batch(case):
    """The run's test samples of a trajectory are its predict_trajectory batch from data.eval_from on, bit for bit,
    and so are the velocities."""
    datamodule, trained, traj, expected = case
    samples = datamodule.samples["test"]
    rows = samples["traj"] == TRAJECTORY
    batch = trained.batch(trained.epoch_inputs(traj))
    assert set(batch) == set(KEYS)
    for key in KEYS:
        assert same_bits(samples[key][rows], batch[key][trained.eval_from:]), key
    assert batch["branch"].shape[-1] == branch_dim(trained.use_imu) == trained.config.variant.branch_dim
    with torch.inference_mode():  # one sample at a time, as the expected velocities
        data_module = [trained.estimator({k: v[i:i + 1] for k, v in samples.items()}).numpy()[0]
                       for i in rows.nonzero()[:, 0].tolist()]
    assert np.array_equal(np.array(data_module), expected[trained.eval_from:])


def test_the_model_input_table_gives_the_trajectory_predictions(case):
    """predict_table(model_input(traj)): the MLflow model's input builds the trajectory's batch again."""
    _, trained, traj, _ = case
    table = trained.model_input(traj)
    inputs = trained.table_inputs(trained.check_table(table))
    batch = trained.batch(trained.epoch_inputs(traj))
    for key, value in trained.batch(inputs).items():
        assert same_bits(value, batch[key]), key
    assert np.array_equal(trained.predict_table(table)[PRED].to_numpy(), trained.predict_trajectory(traj)[PRED])


def stream_batches(trained, feed) -> tuple[list[dict], np.ndarray, np.ndarray]:
    """A fresh stream fed `feed` (t, beams, imu) epoch by epoch: its batches, its velocities and the eager export
    wrapper's velocities on the stream's float64 window (the float32 `push` window rounds the beams first)."""
    wrapper = ExportedEstimator(trained).eval()
    stream = trained.stream()
    batches, stepped, exported = [], [], []
    for epoch in feed:
        stepped.append(stream.step(*epoch))
        batches.append(stream.batch())
        window = [torch.from_numpy(stream.rows[name])[None] for name in ("beams", "mask", "imu")]
        t = torch.from_numpy(elapsed(np.array([[stream.t]]), stream.t0))
        with torch.inference_mode():
            exported.append(wrapper(*window, t, torch.from_numpy(stream.imu_raw)[None]).numpy()[0])
    return batches, np.array(stepped), np.array(exported)


def test_the_stream_and_the_export_wrapper_give_the_trajectory_batch(case):
    """Epoch by epoch (the first STREAM_EPOCHS) the stream builds row k of the trajectory's batch, and its velocity,
    the export wrapper's and predict_trajectory's (batch size 1) are equal bit for bit.

    Fed a recorded trajectory (replay: the raw IMU samples), the stream takes u_k as their mean, the data module as a
    difference of cumulative sums: the branch's IMU channels may differ by one float32 ulp, the rest is equal. Fed
    the data module's u_k as the epoch's one IMU sample, the branch is equal too; its raw IMU window is not then,
    so an estimator reading it (BeamsNetV1, which never reads the branch) is compared on the replay."""
    _, trained, traj, expected = case
    inputs = trained.epoch_inputs(traj)
    rows = [trained.batch(inputs, slice(k, k + 1)) for k in range(STREAM_EPOCHS)]
    replay = list(trained.replay(traj))[:STREAM_EPOCHS]
    means = [(t, beams, inputs["imu"][k][None]) for k, (t, beams, _) in enumerate(replay)]
    replayed, v_replay, exported_replay = stream_batches(trained, replay)
    fed_means, v_means, exported_means = stream_batches(trained, means)
    for k, (row, a, b) in enumerate(zip(rows, replayed, fed_means, strict=True)):
        for key in ("tau", "beams", "mask", "y", "imu_raw"):
            assert same_bits(a[key], row[key]), (k, key)
        assert same_bits(b["branch"], row["branch"]), k
        branch, got = row["branch"].numpy(), a["branch"].numpy()
        assert np.array_equal(got[..., :4], branch[..., :4]), k  # the beams y^p
        assert (np.abs(got - branch) <= np.spacing(np.abs(branch))).all(), k
    reads_raw = trained.reads_raw_imu()
    stepped, exported = (v_replay, exported_replay) if reads_raw else (v_means, exported_means)
    assert np.array_equal(stepped, expected[:STREAM_EPOCHS])
    assert np.array_equal(exported, stepped.astype(np.float32))


def test_the_traced_export_computes_what_the_wrapper_computes(case):
    """TorchScript of the wrapper, fed the stream's float32 window (push), gives the eager wrapper's velocity."""
    _, trained, traj, _ = case
    wrapper = ExportedEstimator(trained).eval()
    stream = trained.stream()
    feed = [as_tensors(stream.push(*epoch)) for epoch, _ in zip(trained.replay(traj), range(12), strict=False)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TracerWarnings on constant shapes
        traced = torch.jit.trace(wrapper, feed[0], check_trace=False)
    with torch.inference_mode():
        for x in feed:
            assert torch.equal(traced(*x), wrapper(*x))


def test_masking_and_normalization_are_the_data_modules():
    """y^p = M y: a masked beam is 0 whatever it holds (NaN too); normalized in float64, rounded once to float32."""
    beams = torch.tensor([[[1.5, np.nan, -2.0, 7.0]]], dtype=torch.float64)
    mask = torch.tensor([[[1.0, 0.0, 1.0, 0.0]]], dtype=torch.float64)
    assert torch.equal(measured(beams, mask), torch.tensor([[[1.5, 0.0, -2.0, 0.0]]], dtype=torch.float64))
    norm = Normalizer(np.full(4, 0.1), np.full(4, 3.0), 100.0, 7.0)
    y = measured(beams, mask)
    batch = BatchBuilder(norm, use_imu=False)(y, mask, torch.zeros(1, 1, 6), torch.tensor([[0.3]], dtype=torch.float64))
    assert batch["branch"].dtype == torch.float32 and "imu_raw" not in batch
    assert np.array_equal(batch["branch"].numpy(), ((y.numpy() - 0.1) / 3.0).astype(np.float32))
    assert np.array_equal(batch["tau"].numpy(), np.array([[(0.3 - 100.0) / 7.0]], np.float32))
    assert torch.equal(batch["y"], y[:, -1].float())
