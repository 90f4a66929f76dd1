"""The paper's DVL-DeepONet rows under the authors' released protocol and this project's, beside the
paper; the ablation that switches the authors' settings back one at a time; the clock leakage check.

The study's runs come from several sweeps (conf/experiment/protocols.yaml): `python -m dvl_deeponet.report
study=protocols sweep=all`. The rescore/* metrics come from experiments/rescore.py.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from omegaconf import DictConfig

from ..paper import entries
from ..runs import integer_tag
from ..sentences import sentence
from ..study import Study, Tables

PROTOCOLS = {"authors": "Authors' protocol", "ours": "This project's protocol"}
VRMSE = "metrics.test/vrmse"
RESCORED = {"local clock": "metrics.rescore/local_clock/vrmse",
            "constant clock": "metrics.rescore/constant_clock/vrmse",
            "test outages": "metrics.rescore/test_outages/vrmse",
            "test full beams": "metrics.rescore/test_full_beams/vrmse"}
# The settings in which the authors' protocol differs, by the names of conf/ablation/ (docs/design.md, "Two protocols").
SETTINGS = {
    "clock": "the trunk reads the time on one clock through trajectories 1-13",
    "loss": "MSE of the standardized velocity + 0.1 beam MSE, the head outputs the standardized velocity",
    "layers": "BatchNorm in the branch, LayerNorm and dropout in the head (SiLU throughout)",
    "schedule": "ReduceLROnPlateau and early stopping on the validation loss, whose best epoch is kept",
    "optimizer": "AdamW weight decay 1e-5, gradient clipping at norm 5",
    "imu": "IMU mean over [t_{k-1}, t_k)",
    "network": "II: the notebook's own network (no BatchNorm, branch pooled over time, latent 32, dropout 0.05)",
    "epochs": "II: lr 1e-4 and 50 epochs",
    "branches": "III: eleven branches, one per missing-beam pattern, and training windows losing 1-2 beams with "
                "probability 0.6 (no outages in the training data)",
    "test beams": "III: all four beams in validation and test",
}
COMMON = "clock, loss, layers, schedule, optimizer, imu"
DIFFERENCES = {"I": COMMON, "II": f"{COMMON}, network, epochs", "III": f"{COMMON}, branches, test beams"}


def frame(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs with a protocol (untagged: ours), an ablation ('' for none) and an int window."""
    out = runs.copy()
    for column, default in (("tags.protocol", "ours"), ("tags.ablation", "")):
        out[column] = out[column].fillna(default) if column in out else default
    out["tags.window"] = integer_tag(out, "tags.window")
    return out


def select(runs: pd.DataFrame, protocol: str, variant: str, split: str = "S1", window: int = 2) -> pd.DataFrame:
    """The DeepONet runs of one protocol and setting, without ablation (LS's runs are the reference, not a row)."""
    rows = runs[(runs["tags.protocol"] == protocol) & (runs["tags.variant"] == variant) & (runs["tags.split"] == split)
                & (runs["tags.window"] == window) & (runs["tags.ablation"] == "")]
    return rows[rows["tags.model"] != "ls"]


def spread(values: pd.Series, digits: int = 3) -> str:
    """'mean ± std (n)' over seeds; '--' for none."""
    values = values.dropna()
    if values.empty:
        return "--"
    if len(values) == 1:
        return f"{values.iloc[0]:.{digits}f} (1)"
    return f"{values.mean():.{digits}f} ± {values.std():.{digits}f} ({len(values)})"


def paper(table: str, variant: str, split: str, metric: str, window: int | None = None) -> float:
    """The paper's DeepONet value of a table, NaN if none."""
    values = entries(table, metric)
    values = values[(values["row"] == "deeponet") & (values["variant"] == variant) & (values["split"] == split)]
    if window is not None:
        values = values[values["window"] == window]
    return float(values["value"].iloc[0]) if len(values) else np.nan


def improvement(runs: pd.DataFrame, protocol: str, split: str) -> pd.Series:
    """Per seed, (LS − DeepONet-I) / LS × 100 of one split (Table 8), against the LS run of the same split."""
    ls = runs[(runs["tags.model"] == "ls") & (runs["tags.split"] == split) & (runs["tags.variant"] == "I")]
    if ls.empty:
        return pd.Series(dtype=float)
    reference = ls[VRMSE].iloc[0]
    return (reference - select(runs, protocol, "I", split)[VRMSE]) / reference * 100


def best_window(runs: pd.DataFrame, protocol: str) -> str:
    """Fig. 5: the window with the lowest mean VRMSE of DeepONet-I on S1, and that mean."""
    rows = runs[(runs["tags.protocol"] == protocol) & (runs["tags.variant"] == "I") & (runs["tags.split"] == "S1")
                & (runs["tags.ablation"] == "") & (runs["tags.model"] != "ls")]
    means = rows.groupby("tags.window")[VRMSE].mean()
    if len(means) < 2:
        return "--"
    return f"W = {means.idxmin()} ({means.min():.3f}; W = 2: {means.get(2, np.nan):.3f}; {len(means)} windows)"


def rows_table(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per paper row: the paper's value, the authors' protocol, this project's, the settings that differ."""
    rows = []
    for table, variant in (("Table 4", "I"), ("Table 5", "II")):
        rows.append({"Row": f"{table}: DVL-DeepONet-{variant}, S1, VRMSE (m/s)",
                     "Paper": f"{paper(table, variant, 'S1', 'vrmse'):.3f}",
                     **{name: spread(select(runs, p, variant)[VRMSE]) for p, name in PROTOCOLS.items()},
                     "Settings that differ": DIFFERENCES[variant]})
    for beams, own, column in (("all four test beams (the notebook's test)", "authors", RESCORED["test full beams"]),
                               ("outages in test (the paper's text)", "ours", RESCORED["test outages"])):
        cells = {}
        for p, name in PROTOCOLS.items():
            found = select(runs, p, "III")
            cells[name] = spread(found[VRMSE] if p == own else found.get(column, pd.Series(dtype=float)))
        rows.append({"Row": f"Table 6: DVL-DeepONet-III, S1, {beams}, VRMSE (m/s)",
                     "Paper": f"{paper('Table 6', 'III', 'S1', 'vrmse'):.3f}", **cells,
                     "Settings that differ": DIFFERENCES["III"]})
    for split in ("S1", "S2", "S3"):
        rows.append({"Row": f"Table 8: DVL-DeepONet-I, {split}, improvement over LS (%)",
                     "Paper": f"{paper('Table 8', 'I', split, 'improvement'):.0f}",
                     **{name: spread(improvement(runs, p, split), 1) for p, name in PROTOCOLS.items()},
                     "Settings that differ": DIFFERENCES["I"]})
    rows.append({"Row": "Fig. 5: DVL-DeepONet-I, S1, best window (mean VRMSE)",
                 "Paper": f"W = 10 ({paper('Fig. 5', 'I', 'S1', 'vrmse', 10):.3f}; W = 2: "
                          f"{paper('Fig. 5', 'I', 'S1', 'vrmse', 2):.3f})",
                 **{name: best_window(runs, p) for p, name in PROTOCOLS.items()},
                 "Settings that differ": DIFFERENCES["I"]})
    return pd.DataFrame(rows)


def ablation_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per setting ablated (scenario, split, window): the authors' protocol, each of its settings switched back alone,
    and this project's protocol, with the change of the mean against the authors'."""
    rows = []
    authors = runs[(runs["tags.protocol"] == "authors") & (runs["tags.model"] != "ls")]
    ablated = authors[authors["tags.ablation"] != ""][["tags.variant", "tags.split", "tags.window"]].drop_duplicates()
    for variant, split, window in ablated.itertuples(index=False):
        setting = (authors["tags.variant"] == variant) & (authors["tags.split"] == split) & (
            authors["tags.window"] == window)
        base = select(runs, "authors", variant, split, window)[VRMSE].mean()
        groups = [(switch or "(none: the authors')", found[VRMSE]) for switch, found in
                  authors[setting].groupby("tags.ablation")]
        outages = select(runs, "authors", variant, split, window).get(RESCORED["test outages"])
        if outages is not None and outages.notna().any():  # III: the same weights on this project's test outages
            groups.append(("test beams (the authors' weights, experiments/rescore.py)", outages))
        groups.append(("(all: this project's protocol)", select(runs, "ours", variant, split, window)[VRMSE]))
        for name, values in groups:
            if len(values):
                rows.append({"Scenario": variant, "Split": split, "W": str(window),
                             "Setting switched to this project's": name, "VRMSE (m/s)": spread(values),
                             "Change (m/s)": "" if name.startswith("(none") else f"{values.mean() - base:+.4f}"})
    return pd.DataFrame(rows)


def leakage_table(runs: pd.DataFrame) -> pd.DataFrame:
    """The kept weights scored with the trunk on each epoch's local time and on a constant (experiments/rescore.py)."""
    rows = []
    rescored = runs[runs["tags.ablation"] == ""]
    groups = rescored.groupby(["tags.protocol", "tags.variant", "tags.split"])
    for (protocol, variant, split), found in sorted(groups, key=lambda g: (*g[0][:2], *split_order(g[0][2]))):
        found = found[(found["tags.model"] != "ls") & (found["tags.window"] == 2)]
        if found.empty or RESCORED["constant clock"] not in found or found[RESCORED["constant clock"]].isna().all():
            continue
        rows.append({"Protocol": protocol, "Scenario": variant, "Split": split, "As trained": spread(found[VRMSE]),
                     "Trunk on local time": spread(found[RESCORED["local clock"]]),
                     "Trunk on a constant": spread(found[RESCORED["constant clock"]])})
    return pd.DataFrame(rows)


def split_order(split: str) -> tuple[str, float, str]:
    """Where a split's rows go: by its letter, then its number (S2 before S10); a name of another form after."""
    number = split[1:]
    return split[:1], int(number) if number.isdigit() else np.inf, split


def loto_table(runs: pd.DataFrame) -> pd.DataFrame:
    """DeepONet-I over the LOTO folds per protocol: mean VRMSE and its ratio to LS of the same fold."""
    loto = runs[runs["tags.split"].str.startswith("L") & (runs["tags.ablation"] == "")]
    ls = loto[loto["tags.model"] == "ls"].groupby("tags.split")[VRMSE].first()
    rows = []
    for protocol, found in loto[loto["tags.model"] != "ls"].groupby("tags.protocol"):
        folds = found.groupby("tags.split")[VRMSE].mean()
        ratio = (folds / ls.reindex(folds.index)).dropna()
        rows.append({"Protocol": protocol, "Folds": str(len(folds)), "Runs": str(len(found)),
                     "Mean VRMSE (m/s)": f"{folds.mean():.3f}",
                     "Mean VRMSE ÷ LS": f"{ratio.mean():.3f}" if len(ratio) else "--",
                     "Worst fold ÷ LS": f"{ratio.max():.3f} ({ratio.idxmax()})" if len(ratio) else "--"})
    return pd.DataFrame(rows)


def build(runs: pd.DataFrame, cfg: DictConfig) -> Tables:
    """The rows table, and the ablation, leakage and LOTO tables under it."""
    runs = frame(runs)
    numbers = rows_table(runs)
    notes = [sentence("protocols.protocols"), sentence("protocols.rescored"),
             sentence("protocols.settings", settings="; ".join(f"{name}: {what}" for name, what in SETTINGS.items()))]
    more = [(title, table) for title, table in (
        ("Ablation: one of the authors' settings switched back to this project's", ablation_table(runs)),
        ("Clock leakage: the kept weights with the trunk's time replaced (experiments/rescore.py)",
         leakage_table(runs)),
        ("LOTO, DeepONet-I: 13 folds, each trajectory the test trajectory once", loto_table(runs)),
    ) if not table.empty]
    return Tables(numbers, numbers, notes, more=more)


PROTOCOLS_STUDY = Study("protocols", "The paper's DeepONet rows under the authors' released protocol and "
                        "this project's", build, order=20)
