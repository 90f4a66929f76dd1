"""Figs. 3 and 6: top views of the A-KIT trajectories from their ground-truth positions."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from ..conf import CONFIG_MODULE
from ..data.akit import Trajectory, default_root, load_trajectories
from ..errors import DataError
from ..scoring.plots import plt
from .writers import save

EARTH_RADIUS = 6378137.0  # m, WGS 84 equatorial


def split_test_ids() -> dict[str, list[int]]:
    """The test trajectories of each split (the paper's Table 7, as conf/split/*.yaml hold it)."""
    folder = resources.files(CONFIG_MODULE) / "split"
    splits = [OmegaConf.create(f.read_text()) for f in sorted(folder.iterdir(), key=lambda f: f.name)
              if f.name.endswith(".yaml")]
    return {split.name: list(split.test) for split in splits if "fold" not in split}  # LOTO tests every one


def report_trajectories(cfg: DictConfig, ids, what: str) -> dict[int, Trajectory] | None:
    """Trajectories ids from the report's data (data_root, cache_dir); None, with a note that `what` is skipped,
    without them: the figures that need the data are optional, a report of runs needs none."""
    root = Path(cfg.data_root) if cfg.data_root else default_root()
    try:
        return load_trajectories(root, ids, cfg.cache_dir)
    except DataError as err:
        print(f"note: {what} skipped: {err}")
        return None


def trajectory_maps(cfg: DictConfig, folder: Path) -> list[Path]:
    """Figs. 3 and 6: top views (east vs north, m) of all 13 trajectories and of the six test ones of S1-S3."""
    found = report_trajectories(cfg, range(1, 14), "trajectory maps (Figs. 3, 6)")
    if found is None:
        return []
    tracks = {i: local_plane(t.gt) for i, t in found.items()}
    tests = split_test_ids()
    split_of = {i: s for s, ids in tests.items() for i in ids}
    test_ids = [i for ids in tests.values() for i in ids]
    return [
        save(map_grid(tracks, list(tracks), 5, "Fig. 3: top view of the 13 A-KIT trajectories", {}),
             folder / "fig3_trajectories.png"),
        save(map_grid(tracks, test_ids, 3, "Fig. 6: test trajectories of the cross-validation splits",
                      {i: f" ({split_of[i]} test)" for i in test_ids}), folder / "fig6_test_trajectories.png"),
    ]


def local_plane(gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """East and north (m) from the first GT fix: a local tangent plane is exact enough over a few hundred metres."""
    lon, lat = gt[:, 1], gt[:, 2]
    return (lon - lon[0]) * EARTH_RADIUS * np.cos(lat[0]), (lat - lat[0]) * EARTH_RADIUS


def map_grid(tracks: dict, ids: list[int], columns: int, title: str, suffix: dict[int, str]) -> plt.Figure:
    """One panel per trajectory, each from its own start: the missions lie kilometres apart."""
    rows = -(-len(ids) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.2 * rows), layout="constrained",
                             squeeze=False)
    for ax in axes.flat[len(ids):]:
        ax.set_visible(False)
    for ax, i in zip(axes.flat, ids, strict=False):
        east, north = tracks[i]
        ax.plot(east, north, lw=1.2)
        ax.plot(east[0], north[0], "o", color="C2", ms=5, label="start")
        ax.plot(east[-1], north[-1], "s", color="C3", ms=5, label="end")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(title=f"Trajectory {i}{suffix.get(i, '')}", xlabel="east [m]", ylabel="north [m]")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(loc="best", fontsize="small")
    fig.suptitle(title)
    return fig
