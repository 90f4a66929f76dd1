"""AkitDataModule: noisy beams, outages, windows and normalization per split, held as tensors (batch contract).

A plain class, not Lightning's LightningDataModule: a run that fits nothing reads its data without Lightning; a
Trainer takes its loaders (training.fit)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config.checks import finite, whole
from ..errors import ConfigError, DataError
from ..physics import beam_matrix, draw_rng, trajectory_rng
from .akit import Trajectory, default_root, load_trajectories
from .batch import Batch, elapsed
from .envelope import Envelope
from .ground_truth import gt_at
from .inputs import (
    CLOCKS,
    IMU_INTERVALS,
    SUBSETS,
    Normalizer,
    TensorBatches,
    branch_channels,
    clock_origins,
    epoch_inputs,
    make_samples,
    read_input_settings,
)
from .layout import N_TRAJECTORIES, resolve_checks
from .manifest import RELEASES


class AkitDataModule:
    """Windowed IMU/DVL tensors of one cross-validation split of A-KIT (paper section 4.1, Table 7)."""

    def __init__(
        self,
        split: dict[str, Sequence[int]],
        root: str | None = None,
        window: int = 2,
        use_imu: bool = True,
        partial_beams: bool = False,
        eval_from: int = 19,
        batch_size: int = 128,
        eval_batch_size: int = 4096,
        noise: dict | None = None,
        outage: dict | None = None,
        beam_angle_deg: float = 20.0,
        azimuths_deg: Sequence[float] = (45.0, 135.0, 225.0, 315.0),
        cache_dir: str | None = None,
        download: str | bool = "auto",
        download_base_url: str = "https://raw.githubusercontent.com/ansfl/A-KIT",
        release: str = "original",
        seed: int = 0,
        checks: dict | None = None,
        attitude: dict | None = None,
        clock: str = "local",
        imu_interval: str = "previous",
        chunk: int = 1,
        drift_draws: int = 5,
    ):
        self.trainer = None  # the Trainer fitting on it (training.fit), whose epoch picks the training noise and order
        self.split = {name: [int(i) for i in split[name]] for name in ("train", "val", "test")}
        self.fold = split.get("fold")  # a LOTO split (conf/split/loto.yaml) derives its lists from it
        self.root = root
        self.window = window
        self.use_imu = use_imu
        self.partial_beams = partial_beams
        self.eval_from = eval_from
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.noise_config = {} if noise is None else noise
        self.outage_config = {} if outage is None else outage
        self.beam_angle_deg = beam_angle_deg
        self.azimuths_deg = azimuths_deg
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self.download = download
        self.download_base_url = download_base_url
        self.release = release
        self.seed = seed
        self.checks = resolve_checks(checks)  # data.checks: gap limits and plausible ranges of the files
        self.attitude_config = {} if attitude is None else attitude
        self.clock = clock
        self.imu_interval = imu_interval
        self.chunk = chunk
        self.drift_draws = drift_draws
        self.check()
        # the inputs' settings, read as inference reads a trained run's (data.inputs.read_input_settings)
        self.settings = read_input_settings({
            "window": window, "eval_from": eval_from, "use_imu": use_imu, "partial_beams": partial_beams,
            "noise": noise, "outage": outage, "beam_angle_deg": beam_angle_deg, "azimuths_deg": azimuths_deg,
            "attitude": self.attitude_config, "checks": checks, "clock": clock, "imu_interval": imu_interval})
        self.attitude = self.settings.attitude  # data.attitude: gravity-compensated IMU inputs; fitted in setup
        self.noise, self.noise_seed = self.settings.noise, self.settings.noise_seed
        self.resample_train, self.outage, self.H = self.settings.resample_train, self.settings.outage, self.settings.H
        self.trajectories: dict[int, Trajectory] = {}
        self.origins: dict[int, float] = {}  # each trajectory's clock time of t = 0 s (data.clock)
        self.samples: dict[str, Batch] = {}
        self.normalizer: Normalizer | None = None
        self.envelope: Envelope | None = None  # what the training inputs were (setup)

    def check(self) -> None:
        """Stop on a configuration that cannot be served, before any data is read."""
        for name in ("batch_size", "eval_batch_size"):
            whole(getattr(self, name), f"data.{name}", 1, what="a whole number of samples")
        whole(self.chunk, "data.chunk", 1, what="a whole number of consecutive epochs")
        if self.batch_size % self.chunk:
            raise ConfigError(f"data.chunk={self.chunk}: expected a divisor of data.batch_size={self.batch_size} "
                              "(a mini-batch holds whole runs of consecutive epochs)")
        whole(self.drift_draws, "data.drift_draws", 0, what="a whole number of noise draws")
        for name, value, allowed in (("clock", self.clock, CLOCKS), ("imu_interval", self.imu_interval,
                                                                      IMU_INTERVALS)):
            if value not in allowed:
                raise ConfigError(f"data.{name}={value}: expected one of {', '.join(allowed)}")
        if self.release not in RELEASES:
            raise ConfigError(f"data.release={self.release}: expected one of {', '.join(RELEASES)}")
        self.check_inputs()
        whole(self.eval_from, "data.eval_from", 0, what="a whole number of epochs")
        if self.window < 1:
            raise ConfigError(f"data.window={self.window}: expected a window of at least 1 epoch")
        if self.window > self.eval_from + 1:
            raise ConfigError(
                f"data.window={self.window} is larger than data.eval_from + 1 = {self.eval_from + 1}: "
                "every estimator is scored from epoch eval_from on, so the window must fit before it"
            )
        if self.fold is not None:  # before the lists: a bad fold leaves them empty
            whole(self.fold, "split.fold", 1, N_TRAJECTORIES, what="a fold (the test trajectory)")
        sets = {name: set(ids) for name, ids in self.split.items()}
        for name, ids in sets.items():
            if not ids or not ids <= set(range(1, N_TRAJECTORIES + 1)):
                raise ConfigError(f"split.{name}={sorted(ids)}: expected trajectory ids from 1 to 13")
        if sets["train"] & (sets["val"] | sets["test"]) or sets["val"] & sets["test"]:
            raise ConfigError(f"split: train/val/test trajectories overlap: {self.split}")

    def check_inputs(self) -> None:
        """data.noise, data.outage and the beam geometry: values the input synthesis can serve (their keys and
        types are schema.AkitDataConfig's, checked by Hydra; Attitude checks its own values)."""
        noise, outage = self.noise_config, self.outage_config
        for key in ("scale", "bias"):
            if key in noise:
                finite(noise[key], f"data.noise.{key}")
        if "sigma" in noise:
            finite(noise["sigma"], "data.noise.sigma", 0.0, what="standard deviation in m/s")
        if "seed" in noise:
            whole(noise["seed"], "data.noise.seed", 0)
        if "every" in outage:
            whole(outage["every"], "data.outage.every", 1, what="a whole number of epochs")
        if "max_missing" in outage:
            whole(outage["max_missing"], "data.outage.max_missing", 1, 3, what="a whole number of beams",
                  note=" (physics.outage_mask removes 1..max_missing of the 4 beams at an outage epoch, "
                       "so that at least one beam remains)")
        unknown = [name for name in outage.get("subsets", ()) if name not in SUBSETS]
        if unknown or isinstance(outage.get("subsets"), str):
            raise ConfigError(f"data.outage.subsets={outage['subsets']}: expected a list of {', '.join(SUBSETS)}")
        angle = finite(self.beam_angle_deg, "data.beam_angle_deg", what="angle in degrees")
        if not 0 < angle < 90:
            raise ConfigError(f"data.beam_angle_deg={angle:g}: expected an angle from the vertical in (0, 90) degrees")
        azimuths = self.azimuths_deg
        if isinstance(azimuths, str) or not isinstance(azimuths, Sequence) or len(azimuths) != 4:
            raise ConfigError(f"data.azimuths_deg={azimuths}: expected four azimuths in degrees, one per Janus beam")
        for i, azimuth in enumerate(azimuths):
            finite(azimuth, f"data.azimuths_deg[{i}]", what="azimuth in degrees")
        if np.linalg.matrix_rank(beam_matrix(angle, list(azimuths)).numpy()) < 3:
            raise ConfigError(f"data.azimuths_deg={list(azimuths)}: the four beams do not span 3-D velocity "
                              "(expected at least three different azimuths)")

    def resolve_root(self) -> Path:
        """The data folder; the default folder is downloaded when missing, an explicit one only on request."""
        root = Path(self.root) if self.root else default_root()
        if root.exists():  # a file, or a folder that is no A-KIT copy: load_trajectories says what it is
            return root
        if self.download is True or (self.download == "auto" and not self.root):
            from .download import download_akit

            return download_akit(root, release=self.release, base_url=self.download_base_url)
        raise DataError(
            f"data.root={root} does not exist: point data.root (or $DVL_DEEPONET_DATA) at an A-KIT copy, "
            "or add data.download=true to fetch the release from GitHub into it"
        )

    def setup(self, stage: str | None = None) -> None:
        if self.samples:
            return
        ids = [i for name in ("train", "val", "test") for i in self.split[name]]
        self.data_root = self.resolve_root()
        self.trajectories = load_trajectories(self.data_root, ids, self.cache_dir, self.checks)
        for i, traj in self.trajectories.items():
            if len(traj.t) <= self.eval_from:
                raise DataError(f"trajectory {i} has {len(traj.t)} DVL epochs, "
                                f"expected more than data.eval_from={self.eval_from}")
        self.origins = clock_origins(self.trajectories, self.clock)
        if self.attitude.fits:  # the IMU alignment, from the training trajectories only
            self.attitude = self.attitude.fitted([self.trajectories[i] for i in self.split["train"]])
        inputs = {i: self.epoch_inputs(i) for i in ids}
        train = [inputs[i] for i in self.split["train"]]
        # Statistics from the training trajectories only: validation and test never shape the inputs.
        self.normalizer = Normalizer.fit(
            np.concatenate([branch_channels(x, self.use_imu) for x in train]),
            np.concatenate([elapsed(x["t"], x["origin"]) for x in train]),
        )
        self.envelope = Envelope.fit(train, [self.trajectories[i].imu[:, 0] for i in self.split["train"]])
        for name, split_ids in self.split.items():
            start = self.window - 1 if name == "train" else self.eval_from
            self.samples[name] = make_samples({i: inputs[i] for i in split_ids}, self.normalizer,
                                              self.window, start, self.use_imu)

    def describe(self) -> str:
        """What setup read, in one line: each subset's trajectories and windows, and the folder they came from."""
        windows = [len(self.samples[name]["v"]) for name in SUBSETS]
        subsets = ", ".join(f"{name} {','.join(map(str, self.split[name]))} ({n}{' windows' * (not k)})"
                            for k, (name, n) in enumerate(zip(SUBSETS, windows, strict=True)))
        return f"{subsets} from {self.data_root}"

    def digest(self, subset: str) -> str:
        """What one subset (train/val/test) read, byte for byte: sha1 over its trajectories' file digests."""
        return hashlib.sha1("".join(self.trajectories[i].digest for i in self.split[subset]).encode()).hexdigest()

    def epoch_inputs(self, traj_id: int, epoch: int | None = None,
                     rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """Inputs of one trajectory; `epoch` draws fresh training noise (data.noise.resample_train), `rng` another
        draw of eq. 44 (draw_samples, which also carry the GT attitude R_k and the intervals t_k - t_{k-1}: what a
        drift is computed from). A training trajectory carries them too under data.chunk > 1 (the drift loss)."""
        redraw = rng is not None
        if not redraw:
            rng = trajectory_rng(self.noise_seed, traj_id, *([] if epoch is None else [epoch]))
        subset = next(name for name in SUBSETS if traj_id in self.split[name])
        outages = self.partial_beams and subset in self.outage["subsets"]
        traj = self.trajectories[traj_id]
        inputs = epoch_inputs(traj, self.H, self.noise, rng, outages, self.outage["every"],
                              self.outage["max_missing"], self.attitude, self.origins.get(traj_id),
                              self.imu_interval)
        if redraw or (subset == "train" and self.chunk > 1):
            inputs["rotation"] = gt_at(traj.gt, traj.t, f"{traj.file('GT')}: GT")[0]
            inputs["dt"] = np.diff(traj.t, prepend=traj.t[0] - np.median(np.diff(traj.t)))
        return inputs

    def draw_samples(self, subset: str, draw: int) -> Batch:
        """The samples of the validation or test trajectories under the d-th redraw of eq. 44 (noise and outages;
        physics.draw_rng): the drift score's K draws, the same for every estimator of the study."""
        inputs = {i: self.epoch_inputs(i, rng=draw_rng(self.noise_seed, i, draw)) for i in self.split[subset]}
        return make_samples(inputs, self.normalizer, self.window, self.eval_from, self.use_imu)

    def train_samples(self, epoch: int) -> Batch:
        if not self.resample_train or epoch == 0:
            return self.samples["train"]
        inputs = {i: self.epoch_inputs(i, epoch) for i in self.split["train"]}
        return make_samples(inputs, self.normalizer, self.window, self.window - 1, self.use_imu)

    def current_epoch(self) -> int:
        """The trainer's epoch (0 outside a fit): it picks a training epoch's noise and batch order."""
        return self.trainer.current_epoch if self.trainer is not None else 0

    def train_batches(self, seed: int) -> TensorBatches:
        """The training batches of seed `seed`: its order of every epoch."""
        return TensorBatches(self.train_samples, self.batch_size, shuffle=True, seed=seed, epoch=self.current_epoch,
                             chunk=self.chunk)

    def train_dataloader(self) -> TensorBatches:
        return self.train_batches(self.seed)

    def val_dataloader(self) -> TensorBatches:
        return TensorBatches(lambda _: self.samples["val"], self.eval_batch_size, shuffle=False)

    def test_dataloader(self) -> TensorBatches:
        return TensorBatches(lambda _: self.samples["test"], self.eval_batch_size, shuffle=False)

    def state_dict(self) -> dict:
        """What a trained estimator's inputs take from the training trajectories: the normalization, the IMU
        alignment (None without one) and what the training inputs were (envelope.Envelope: inference refuses or
        falls back outside it); every checkpoint holds it under INPUTS_KEY (`checkpoint_inputs`)."""
        return {"normalizer": self.normalizer.state_dict() if self.normalizer else None,
                "alignment": self.attitude.alignment,
                "envelope": self.envelope.state() if self.envelope else None}

    def load_state_dict(self, state: dict) -> None:
        if state.get("normalizer"):
            self.normalizer = Normalizer(**state["normalizer"])
        if state.get("alignment"):
            self.attitude = replace(self.attitude, **state["alignment"])
        if state.get("envelope"):
            self.envelope = Envelope.from_state(state["envelope"])
