"""The types of the config groups users override most (Hydra structured configs, registered in its ConfigStore).

Each yaml names its schema first in its defaults list (e.g. conf/data/akit.yaml: `/schema/data/akit@_here_`): Hydra
then refuses an unknown key and converts or refuses a value of the wrong type while composing, and entry.py says
so in one `error:` line. The values and their comments stay in the yaml (MISSING here: one source of defaults);
what a value may be beyond its type (a range, a trajectory that exists) is checked by hand where it is used.
Light on purpose (dataclasses, Hydra and OmegaConf only): the configs load without numpy or the data layer.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from ..errors import ConfigError

SCHEMA_GROUP = "schema"  # a group of its own: `split=S9` lists S1, S2, S3, loto, never a schema (--help lists it)


@dataclass
class RunConfig:
    """conf/config.yaml's run-level keys."""

    seed: int = MISSING
    study: str = MISSING
    search: str | None = MISSING
    seeds: int = MISSING
    members: int = MISSING
    ckpt_path: str | None = MISSING
    threads: int = MISSING
    flush_denormal: bool = MISSING
    protocol: str = MISSING


@dataclass
class SplitConfig:
    """conf/split/S*.yaml: the train, validation and test trajectories (paper Table 7)."""

    name: str = MISSING
    train: list[int] = MISSING
    val: list[int] = MISSING
    test: list[int] = MISSING


@dataclass
class LotoSplitConfig:
    """conf/split/loto.yaml: a leave-one-trajectory-out fold; its lists come from the `loto` resolver."""

    fold: int = MISSING  # first, as in the yaml: the logged config keeps its order
    name: str = MISSING
    train: list[int] = MISSING
    val: list[int] = MISSING
    test: list[int] = MISSING


@dataclass
class VariantConfig:
    """conf/variant/*.yaml: the paper's scenarios I, II, III (the branch input's channels, outages)."""

    name: str = MISSING
    use_imu: bool = MISSING
    partial_beams: bool = MISSING
    branch_dim: int = MISSING


@dataclass
class NoiseConfig:
    """data.noise: the synthetic beam errors (scale, bias, white noise) and their seed (paper section 4.1)."""

    scale: float = MISSING
    bias: float = MISSING
    sigma: float = MISSING
    seed: int = MISSING
    resample_train: bool = MISSING


@dataclass
class OutageConfig:
    """data.outage: variant III's removed beams."""

    every: int = MISSING
    max_missing: int = MISSING
    subsets: list[str] = MISSING


@dataclass
class AttitudeConfig:
    """data.attitude: gravity compensation of the IMU (data/attitude.py's Attitude); rotation and bias are fitted."""

    source: str = MISSING
    ahrs_time_constant_s: float = MISSING
    align: bool = MISSING
    transport: bool = MISSING
    sync: bool = MISSING
    rotation: list[list[float]] | None = MISSING
    bias: list[float] | None = MISSING


@dataclass
class GapsConfig:
    """data.checks.max_gap_s: the longest time between consecutive samples of a file, per sensor, s."""

    DVL: float = MISSING
    IMU: float = MISSING
    GT: float = MISSING


@dataclass
class RangesConfig:
    """data.checks.ranges: the largest plausible |value| per column group."""

    acc: float = MISSING
    gyro: float = MISSING
    dvl_velocity: float = MISSING
    gt_velocity: float = MISSING
    latitude: float = MISSING
    longitude: float = MISSING
    altitude: float = MISSING
    roll_pitch: float = MISSING
    yaw: float = MISSING


@dataclass
class GravityConfig:
    """data.checks.gravity: how far the accelerometer's median norm may lie from gravity, and over what span."""

    tolerance: float = MISSING
    min_span_s: float = MISSING


@dataclass
class ChecksConfig:
    """data.checks: what every trajectory read must pass."""

    max_gap_s: GapsConfig = field(default_factory=GapsConfig)
    ranges: RangesConfig = field(default_factory=RangesConfig)
    gravity: GravityConfig = field(default_factory=GravityConfig)


@dataclass
class AkitDataConfig:
    """conf/data/akit.yaml: the arguments of data.datamodule.AkitDataModule."""

    _target_: str = MISSING
    root: str | None = MISSING
    split: Any = MISSING
    window: int = MISSING
    use_imu: bool = MISSING
    partial_beams: bool = MISSING
    eval_from: int = MISSING
    batch_size: int = MISSING
    eval_batch_size: int = MISSING
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    outage: OutageConfig = field(default_factory=OutageConfig)
    attitude: AttitudeConfig = field(default_factory=AttitudeConfig)
    beam_angle_deg: float = MISSING
    azimuths_deg: list[float] = MISSING
    clock: str = MISSING
    imu_interval: str = MISSING
    chunk: int = MISSING
    drift_draws: int = MISSING
    cache_dir: str | None = MISSING
    download: Any = MISSING  # auto, true or false (data.datamodule checks which)
    download_base_url: str = MISSING
    release: str = MISSING
    checks: ChecksConfig = field(default_factory=ChecksConfig)


SCHEMAS = {"run": RunConfig, "split/list": SplitConfig, "split/loto": LotoSplitConfig, "variant": VariantConfig,
           "data/akit": AkitDataConfig}
# The root stays open to the groups' keys (data, model, ...) and an experiment's or a search's own (hparams_search)
# while it is composed; Hydra closes it (struct) before the command line's overrides, so `nonsense=1` is refused.
FLAGS = {"run": {"struct": False}}


def register() -> None:
    """Store every schema as schema/<name> in Hydra's ConfigStore (before a config is composed)."""
    store = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        group, _, leaf = f"{SCHEMA_GROUP}/{name}".rpartition("/")
        store.store(group=group, name=leaf, node=OmegaConf.structured(node, flags=FLAGS.get(name)))


def check_keys(cfg: DictConfig) -> None:
    """Every key of a node typed by a schema here is one of its fields, else a ConfigError naming the option:
    Hydra adds a key given as `+data.noise.sigmaa=1` even to a typed node (the root's `+key=value` adds one)."""
    for key, node in cfg.items_ex(resolve=False):
        if typed(node):
            check_fields(node, str(key))


def typed(node) -> bool:
    """Whether `node` is a config typed by one of the schemas of this module."""
    schema = OmegaConf.get_type(node) if isinstance(node, DictConfig) else None
    return is_dataclass(schema) and schema.__module__ == __name__


def check_fields(node: DictConfig, path: str) -> None:
    """The keys of the typed `node` (at the dotted `path`) and of its typed sub-nodes are its schema's fields."""
    names = [f.name for f in fields(OmegaConf.get_type(node))]
    for key, value in node.items_ex(resolve=False):
        if key not in names:
            raise ConfigError(f"{path}.{key}: unknown option, expected one of {', '.join(names)}")
        if typed(value):
            check_fields(value, f"{path}.{key}")
