"""The A-KIT layout: thirteen trajectories, each a folder of three CSV files with these columns, their nominal rates,
and the default checks a file is held to (data.checks)."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import ConfigError

N_TRAJECTORIES = 13
ENV_ROOT = "DVL_DEEPONET_DATA"


COLUMNS = {
    "DVL": ["Time [s]", "DVL X [m/s]", "DVL Y [m/s]", "DVL Z [m/s]"],
    "IMU": [
        "Time [s]", "ACC X [m/s^2]", "ACC Y [m/s^2]", "ACC Z [m/s^2]",
        "GYRO X [rad/s]", "GYRO Y [rad/s]", "GYRO Z [rad/s]",
    ],
    "GT": [
        "Time [s]", "Longitude [rad]", "Latitude [rad]", "Altitude [m]",
        "V North [m/s]", "V East [m/s]", "V Down [m/s]", "Roll [rad]", "Pitch [rad]", "Yaw [rad]",
    ],
}
# The plausibility group (data.checks.ranges.<group>) of each column, by its meaning in the corrected
# release; None: the time column, which the order, rate and gap checks cover.
GROUPS = {
    "DVL": [None, *["dvl_velocity"] * 3],
    "IMU": [None, *["acc"] * 3, *["gyro"] * 3],
    "GT": [None, "longitude", "latitude", "altitude", *["gt_velocity"] * 3, "roll_pitch", "roll_pitch", "yaw"],
}


@cache
def packaged_data() -> dict[str, Any]:
    """conf/data/akit.yaml read as plain YAML (its interpolations as text): the one source of data.*'s defaults.

    Found without importing dvl_deeponet.conf, which registers the Hydra schemas.

    Returns:
        Its keys and values; a caller takes a copy of what it changes."""
    folder = importlib.util.find_spec("dvl_deeponet.conf").submodule_search_locations[0]
    return yaml.safe_load((Path(folder) / "data" / "akit.yaml").read_text())


# The defaults of data.checks. The YAML gives, beside each, what all 13 real trajectories measure: largest spacing
# of consecutive samples, largest |value| per column group, the accelerometer's median |f|.
DEFAULT_CHECKS = packaged_data()["checks"]
# Nominal sample periods and the relative tolerance on the median spacing.
PERIOD = {"DVL": 1.0, "IMU": 0.01, "GT": 1.0}
PERIOD_TOLERANCE = 0.1


# How far a file that another sensor's clock is interpolated over (GT at the DVL and IMU times) may fall short
# of that span at either end: half a DVL interval. Within it every DVL epoch still has its nearest GT sample
# in the file (np.interp holds the end value there, as a nearest-sample match would); beyond it whole epochs
# would be scored against, rotated by or compensated with another epoch's GT (a truncated or time-shifted file).
COVERAGE_SLACK_S = PERIOD["DVL"] / 2
# The raw IMU samples up to each DVL epoch that `Trajectory.imu_raw` gives (BeamsNetV1's input): one DVL interval
# at 100 Hz.
IMU_RAW_SAMPLES = 100


def covers(span_t: np.ndarray, t: np.ndarray, slack: float) -> bool:
    """Whether samples at span_t reach within `slack` seconds of both ends of the times t.

    Args:
        span_t: the sample times of one sensor (s), increasing.
        t: the times to be covered (s), increasing.
        slack: how far (s) the samples may fall short of t at either end.

    Returns:
        True when span_t[0] <= t[0] + slack and span_t[-1] >= t[-1] - slack.
    """
    return bool(span_t[0] <= t[0] + slack and span_t[-1] >= t[-1] - slack)


def csv_path(root: Path, traj: int, sensor: str) -> Path:
    """The CSV file of one sensor of one trajectory in the A-KIT layout.

    Args:
        root: the data root.
        traj: the trajectory's number.
        sensor: "DVL", "IMU" or "GT".

    Returns:
        root/TrajectoryN/{sensor}_trajectoryN.csv.
    """
    return Path(root) / f"Trajectory{traj}" / f"{sensor}_trajectory{traj}.csv"


def resolve_checks(checks: Mapping | None = None) -> dict[str, dict[str, float]]:
    """data.checks over DEFAULT_CHECKS: the limits every file is checked with.

    Args:
        checks: data.checks as composed ({block: {key: value}}; its keys and types are schema.ChecksConfig's,
            checked by Hydra); None, or a block None: the defaults.

    Returns:
        {block: {key: float}}, each block of DEFAULT_CHECKS with the values given over it.

    Raises:
        ConfigError: a value that is not a positive finite number (naming the option).
    """
    checks = {} if checks is None else checks
    resolved = {}
    for block, defaults in DEFAULT_CHECKS.items():
        given = checks.get(block)
        given = {} if given is None else given
        for key, value in given.items():
            if not math.isfinite(value) or value <= 0:
                raise ConfigError(f"data.checks.{block}.{key}={value:g}: expected a positive finite number")
        resolved[block] = defaults | {key: float(value) for key, value in given.items()}
    return resolved
