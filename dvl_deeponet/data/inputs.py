"""The inputs of an estimator, without Lightning: a trajectory's epoch inputs (noisy beams, outages, IMU means), the
normalizer, the windows and the batches of the batch contract, the input settings and the clocks. The data module
(datamodule.py) builds a split's samples with them; inference builds a trajectory's, a table's and a stream's.

`InputSettings` is what data.* says about an estimator's inputs, read once by `read_input_settings`: the data module
and a loaded run's inference read the same values from the same keys."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from ..errors import ConfigError, DataError
from ..physics import NoiseModel, beam_matrix, epoch_seed, outage_mask
from .akit import Trajectory
from .attitude import Attitude
from .batch import Batch, BatchBuilder, branch_rows
from .layout import N_TRAJECTORIES, packaged_data, resolve_checks

NO_ATTITUDE = Attitude()  # the IMU as recorded
SUBSETS = ("train", "val", "test")
OUTAGE_DEFAULTS = packaged_data()["outage"]  # conf/data/akit.yaml's
CLOCKS = ("local", "global")
IMU_INTERVALS = ("previous", "authors")
NAVIGATION_KEYS = {"rotation", "dt"}  # R_k (3 x 3) and t_k - t_{k-1}: the drift draws, training under data.chunk > 1
INPUTS_KEY = "dvl_deeponet.inputs"  # a checkpoint's input state (AkitDataModule.state_dict), a key of our own


def epoch_inputs(
    traj: Trajectory,
    H: np.ndarray,
    noise: NoiseModel,
    rng: np.random.Generator,
    partial_beams: bool,
    outage_every: int = 2,
    outage_max_missing: int = 2,
    attitude: Attitude = NO_ATTITUDE,
    origin: float | None = None,
    imu_interval: str = "previous",
) -> dict[str, np.ndarray]:
    """Per-epoch sensor inputs of one trajectory: measured beams y^p = M y~ (eq. 8), mask, IMU, target; the IMU
    gravity-compensated when data.attitude says so (the paper's inputs by default). `t` is the trajectory's, in s
    since its first DVL epoch (float64, akit.load_trajectory); `origin`: the time of tau's 0 s on it
    (batch.elapsed; default its first epoch, data.clock=local)."""
    origin = traj.t[0] if origin is None else origin
    traj = attitude.compensate(traj)
    v = traj.velocity
    y_full = noise(v @ H.T, rng)  # noise first, masks second: variants I/II/III share the same noise draw
    n = len(v)
    mask = outage_mask(n, rng, outage_every, outage_max_missing) if partial_beams else np.ones((n, 4), bool)
    return {
        "t": traj.t,
        "v": v,
        "y_full": y_full,
        "beams": y_full * mask,
        "mask": mask.astype(np.float64),
        "imu": attitude.without_transport(traj.imu_mean(imu_interval), y_full * mask, mask, H),
        "imu_raw": traj.imu_raw(),
        "origin": np.float64(origin),
    }


def branch_channels(inputs: dict[str, np.ndarray], use_imu: bool) -> np.ndarray:
    """The float64 branch rows B_k (eq. 15) of one trajectory's epoch inputs, as batch.branch_rows lays them out."""
    return branch_rows(torch.from_numpy(inputs["beams"]), torch.from_numpy(inputs["imu"]), use_imu).numpy()


def window_indices(n: int, window: int, start: int) -> np.ndarray:
    """Index matrix (S, W) of the windows [k-W+1 .. k] for k = start..n-1, all inside one trajectory."""
    ends = np.arange(max(start, window - 1), n)
    return ends[:, None] - window + 1 + np.arange(window)[None, :]


class Normalizer:
    """Channel and time statistics from the training trajectories only; saved with the checkpoint."""

    def __init__(self, branch_mean, branch_std, tau_mean, tau_std):
        self.branch_mean = np.asarray(branch_mean, dtype=np.float64)
        self.branch_std = np.asarray(branch_std, dtype=np.float64)
        self.tau_mean = float(tau_mean)
        self.tau_std = float(tau_std)

    @classmethod
    def fit(cls, rows: np.ndarray, t: np.ndarray) -> Normalizer:
        std = rows.std(axis=0)
        return cls(rows.mean(axis=0), np.where(std > 0, std, 1.0), t.mean(), t.std())

    def state_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in vars(self).items()}


def make_samples(
    inputs: dict[int, dict[str, np.ndarray]], norm: Normalizer, window: int, start: int, use_imu: bool
) -> Batch:
    """Stack the windows of several trajectories into the tensors of the batch contract (docs/design.md)."""
    builder = BatchBuilder(norm, use_imu)
    parts: dict[str, list[torch.Tensor]] = {}
    for traj_id, x in inputs.items():
        idx = window_indices(len(x["t"]), window, start)
        k = idx[:, -1]
        sample = builder.windows(x, idx) | {
            "y_full": torch.as_tensor(x["y_full"][k], dtype=torch.float32),
            "v": torch.as_tensor(x["v"][k], dtype=torch.float32),
            # float64: bookkeeping (predictions tables, the drift's intervals t_k - t_{k-1}), never a model input
            "t": torch.as_tensor(x["t"][k], dtype=torch.float64),
            "traj": torch.full((len(k),), traj_id, dtype=torch.long),
        }
        for name in NAVIGATION_KEYS & set(x):  # the drift loss's GT attitude and DVL intervals (data.chunk > 1)
            sample[name] = torch.as_tensor(x[name][k], dtype=torch.float32)
        for name, value in sample.items():
            parts.setdefault(name, []).append(value)
    out = {name: torch.cat(values) for name, values in parts.items()}
    check_finite(out)
    return out


def check_finite(samples: Batch) -> None:
    """Last line of defence: every tensor the model sees is finite, else a DataError naming trajectory and key."""
    # akit.validate makes this unreachable for the files; float32 can still overflow, e.g. on data.noise.scale=1e300.
    for name, value in samples.items():
        if not value.is_floating_point():
            continue
        bad = ~torch.isfinite(value)
        if bad.any():
            row = int(bad.nonzero()[0, 0])  # the first sample (row) with a non-finite entry
            raise DataError(f"trajectory {int(samples['traj'][row])}: input '{name}' of the sample at "
                            f"t = {float(samples['t'][row]):.3f} s is not finite, expected finite model inputs "
                            "(check that trajectory's files and the data.noise settings)")


class TensorBatches:
    """Mini-batches sliced from in-memory tensors: the data set is tiny, so no DataLoader workers or collate.

    `make(epoch)` returns the samples of an epoch (the same tensors unless training noise is resampled);
    `epoch()` is the trainer's epoch, so a run resumed at epoch k draws the samples and order of epoch k.
    """

    def __init__(self, make: Callable[[int], Batch], batch_size: int, shuffle: bool, seed: int = 0,
                 epoch: Callable[[], int] = lambda: 0, chunk: int = 1):
        self.make = make
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = epoch
        self.chunk = chunk  # shuffled in runs of `chunk` consecutive epochs of one trajectory (data.chunk)
        first = make(0)
        self.size = len(first["v"])
        self.runs = chunk_starts(first["traj"], chunk) if chunk > 1 else None

    def __len__(self) -> int:
        return -(-(self.size if self.runs is None else len(self.runs) * self.chunk) // self.batch_size)

    def order(self, epoch: int) -> torch.Tensor:
        """Sample order of an epoch, from a generator seeded by (seed, epoch), not the global RNG state."""
        if not self.shuffle:
            return torch.arange(self.size)
        generator = torch.Generator().manual_seed(epoch_seed(self.seed, epoch))
        if self.runs is None:
            return torch.randperm(self.size, generator=generator)
        starts = self.runs[torch.randperm(len(self.runs), generator=generator)]
        return (starts[:, None] + torch.arange(self.chunk)).reshape(-1)  # whole runs only: a rest is left out

    def __iter__(self) -> Iterator[Batch]:
        epoch = self.epoch()
        samples, order = self.make(epoch), self.order(epoch)
        for i in range(0, len(order), self.batch_size):
            rows = order[i : i + self.batch_size]
            yield {k: v[rows] for k, v in samples.items()}


def chunk_starts(traj: torch.Tensor, chunk: int) -> torch.Tensor:
    """The first sample of every run of `chunk` consecutive epochs that lies inside one trajectory (samples are
    stacked per trajectory in time order, make_samples), back to back from each trajectory's first window."""
    starts = []
    for i in torch.unique_consecutive(traj):
        rows = (traj == i).nonzero()[:, 0]
        starts.append(rows[0] + torch.arange(0, len(rows) - chunk + 1, chunk))
    return torch.cat(starts)


def input_settings(noise: dict | None, outage: dict | None) -> tuple[NoiseModel, int, bool, dict]:
    """The noise and outage part of the input settings.

    Args:
        noise: data.noise (scale, bias, sigma, seed, resample_train); None: the defaults.
        outage: data.outage (every, max_missing, subsets); None: OUTAGE_DEFAULTS.

    Returns:
        (noise model, noise seed, resample_train, outage settings over OUTAGE_DEFAULTS)."""
    noise = dict(noise or {})
    seed = int(noise.pop("seed", 0))
    resample_train = bool(noise.pop("resample_train", False))
    return NoiseModel(**noise), seed, resample_train, OUTAGE_DEFAULTS | dict(outage or {})


@dataclass(frozen=True, eq=False)
class InputSettings:
    """What data.* says about an estimator's inputs, plain values read once (`read_input_settings`).

    Attributes:
        window: W, epochs of history per sample (data.window).
        eval_from: the first epoch k of a trajectory that is scored (data.eval_from).
        use_imu: whether the branch holds the IMU means (data.use_imu = variant.use_imu).
        partial_beams: whether beams go missing (data.partial_beams, variant III).
        beam_angle_deg: the beams' angle from the vertical (data.beam_angle_deg).
        azimuths_deg: the four beams' azimuths (data.azimuths_deg).
        H: the beam matrix (4, 3) of eq. 1 from the two above.
        noise: the beam error model of eq. 44 (data.noise without seed and resample_train).
        noise_seed: data.noise.seed; a trajectory's draw is seeded by (noise_seed, its id).
        resample_train: fresh training noise every epoch (data.noise.resample_train; training only).
        outage: data.outage over OUTAGE_DEFAULTS: every, max_missing, subsets.
        attitude: data.attitude, with the IMU alignment fitted in training where one was given.
        clock: tau's clock (data.clock): local or global.
        imu_interval: the IMU samples of u_k (data.imu_interval): previous or authors.
        checks: data.checks over akit.DEFAULT_CHECKS (gaps, ranges, gravity), as the files are checked.
        ranges: the largest plausible |value| of each inference input group and of v_hat (`plausible_ranges`).
    """

    window: int
    eval_from: int
    use_imu: bool
    partial_beams: bool
    beam_angle_deg: float
    azimuths_deg: tuple[float, ...]
    H: np.ndarray
    noise: NoiseModel
    noise_seed: int
    resample_train: bool
    outage: dict
    attitude: Attitude
    clock: str
    imu_interval: str
    checks: dict
    ranges: dict[str, tuple[float, str]]

    @property
    def gravity(self) -> dict[str, float]:
        """data.checks.gravity: tolerance around 9.80665 m/s^2 and the shortest span judged, min_span_s."""
        return self.checks["gravity"]


def read_input_settings(data: Mapping[str, Any], alignment: Mapping | None = None) -> InputSettings:
    """The input settings of a data config.

    Args:
        data: the keys of conf/data/akit.yaml (a run's `data` node, or the data module's arguments as a dict);
            window, eval_from, use_imu, partial_beams, noise, beam_angle_deg and azimuths_deg are required,
            outage, attitude, checks, clock and imu_interval take conf/data/akit.yaml's values when absent (the
            data module's arguments left out; a logged run's config has them: tracking.versions).
            Values are converted (int, bool, float) but not range-checked: the data module checks them first
            (AkitDataModule.check), and a run's config passed those checks when it trained.
        alignment: the IMU alignment fitted in training ({rotation, bias}, a checkpoint's), over data.attitude's.

    Returns:
        The settings; a ConfigError where data.checks or data.attitude hold values no input can be built with."""
    window, eval_from = int(data["window"]), int(data["eval_from"])
    use_imu, partial_beams = bool(data["use_imu"]), bool(data["partial_beams"])
    angle, azimuths = float(data["beam_angle_deg"]), tuple(float(a) for a in data["azimuths_deg"])
    H = beam_matrix(angle, list(azimuths)).numpy()
    checks = resolve_checks(plain(data.get("checks")) or None)
    ranges = plausible_ranges(checks, H)
    defaults = packaged_data()
    attitude = Attitude(**(defaults["attitude"] | (plain(data.get("attitude")) or {}) | dict(alignment or {})))
    noise, seed, resample_train, outage = input_settings(plain(data["noise"]), plain(data.get("outage")) or None)
    return InputSettings(window, eval_from, use_imu, partial_beams, angle, azimuths, H, noise, seed, resample_train,
                         outage, attitude, str(data.get("clock", defaults["clock"])),
                         str(data.get("imu_interval", defaults["imu_interval"])), checks, ranges)


def plain(node: Any) -> Any:
    """A config node as plain Python, so that nothing of OmegaConf travels into the settings.

    Args:
        node: an OmegaConf node (resolved here), or a plain value.

    Returns:
        dicts and lists of plain values; a plain value as it is."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def plausible_ranges(checks: Mapping | None, H: np.ndarray) -> dict[str, tuple[float, str]]:
    """The plausible inputs and outputs of inference: the ranges of data.checks, which every training file passed.

    Args:
        checks: data.checks (None: the defaults of akit.DEFAULT_CHECKS).
        H: the beam matrix (4, 3), which projects the DVL's velocity range onto the beams.

    Returns:
        {group: (largest plausible |value|, the unit and the option that sets it)} for beam, velocity, acc, gyro."""
    ranges = resolve_checks(checks)["ranges"]
    velocity = ranges["dvl_velocity"]
    # |h . v| <= ||h||_1 max|v_i| for a velocity v inside ±dvl_velocity per axis
    beam = velocity * float(np.abs(H).sum(axis=1).max())
    return {"beam": (beam, f"m/s (data.checks.ranges.dvl_velocity={velocity:g} m/s projected onto the beams)"),
            "velocity": (velocity, "m/s (data.checks.ranges.dvl_velocity)"),
            "acc": (ranges["acc"], "m/s^2 (data.checks.ranges.acc)"),
            "gyro": (ranges["gyro"], "rad/s (data.checks.ranges.gyro)")}


def clock_origins(trajectories: dict[int, Trajectory], clock: str) -> dict[int, float]:
    """Each trajectory's clock time of its 0 s: its first epoch (local), or on one global clock on which the
    thirteen trajectories follow each other in id order, each starting one DVL interval after the previous one's
    last epoch (the authors' notebooks; the trunk then reads where on that clock a trajectory lies)."""
    if clock == "local":
        return {i: float(traj.t[0]) for i, traj in trajectories.items()}
    missing = sorted(set(range(1, N_TRAJECTORIES + 1)) - set(trajectories))
    if missing:
        raise ConfigError(f"data.clock=global: the global clock runs through all {N_TRAJECTORIES} trajectories, "
                          f"the split leaves out {missing}")
    origins, start = {}, 0.0
    for i in range(1, N_TRAJECTORIES + 1):
        t = trajectories[i].t
        origins[i] = float(t[0]) - start
        start += float(t[-1] - t[0]) + float(np.median(np.diff(t)))
    return origins


def checkpoint_inputs(datamodule) -> dict:
    """The checkpoint entry of the data module's input state; a Lightning checkpoint (VelocityModule) and a
    member's (members.save_member_checkpoint) both add it."""
    return {INPUTS_KEY: datamodule.state_dict()}
