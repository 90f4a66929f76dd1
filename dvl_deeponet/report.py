"""Report: the MLflow runs of a study -> the paper's tables (3, 4, 5, 7) and figures (3-6), and `beyond`.

    python -m dvl_deeponet.report study=noise_resilient      # or study=beyond, study=all, sweep=all, out_dir=...

Tables are written as Markdown, CSV (full-precision numbers) and LaTeX under OUT_DIR/<study>/, figures
beside them (the trajectory maps under OUT_DIR/figures/); everything is also logged as the artifacts
of one MLflow run `report-<study>` (tag study=report) in the experiment `<experiment_name>-reports` of the same store.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import hydra
import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT
from omegaconf import DictConfig

from .conf import CONFIG_DIR  # pkg://dvl_deeponet.conf: the top-level conf/, packaged
from .data.akit import default_root, load_trajectories
from .errors import DataError, UserError
from .lifecycle import process_tags
from .metrics import VRMSE
from .plots import plt, vae  # plots selects the Agg backend
from .predictions import PRED, TRUE
from .tracking import git_commit, prepare_store

STUDIES = ("noise_resilient", "dvl_only", "beam_recovery", "window_ablation", "cross_validation", "beyond")
TITLES = {
    "noise_resilient": "Table 3. Noise-resilient estimation: IMU + noisy DVL (variant I), split S1",
    "dvl_only": "Table 4. DVL-only learning: four noisy beams, no IMU (variant II), split S1",
    "beam_recovery": "Table 5. Beam measurement recovery: IMU + partial beams (variant III), split S1",
    "window_ablation": "Fig. 5. Window ablation: DVL-DeepONet-I VRMSE against the window W, split S1",
    "cross_validation": "Table 7. Cross-validation of the noise-resilient scenario (variant I) on S1, S2, S3",
    "beyond": "Beyond the paper: test VRMSE of every estimator per scenario and split, against least squares",
}
# The paper's numbers hold for one setting; a row run in another (e.g. split=S2) gets no paper value.
SETTING = {"noise_resilient": ("I", "S1"), "dvl_only": ("II", "S1"), "beam_recovery": ("III", "S1")}
NAMES = {
    "ls": "Classical LS", "cnn": "Vanilla-CNN", "beamsnet_v1": "BeamsNetV1", "beamsnet_v2": "BeamsNetV2",
    "elc-zero_sway": "ELC (zero sway)", "elc-last_velocity": "ELC (last velocity)", "missbeamnet": "MissBeamNet",
    "kf": "Kalman filter", "deeponet-ls": "DeepONet on LS (residual)", "deeponet-kf": "DeepONet on KF (residual)",
    "deeponet-kf-aug": "DeepONet on KF (residual), fresh noise",
    "cnn-kf-aug": "Vanilla-CNN on KF (residual), fresh noise",
}
# Row order of the paper's tables (the Kalman filter, not in the paper, after LS); DVL-DeepONet last.
ORDER = ["ls", "kf", "cnn", "beamsnet_v1", "beamsnet_v2", "elc-zero_sway", "elc-last_velocity", "missbeamnet",
         "deeponet"]
METRICS = {"vrmse": "VRMSE", "vmae": "VMAE", "r2": "Mean R²", "vaf": "VAF (%)"}
DIGITS = {"vrmse": 3, "vmae": 3, "r2": 3, "vaf": 1, "rmse_x": 3, "rmse_y": 3, "rmse_z": 3, "val_vrmse": 3}

# Tables 3-5: VRMSE, VMAE, mean R², VAF (%), VRMSE gain (%) of DVL-DeepONet over the row.
ELC_PAPER = (1.798, 1.496, -38.428, -929, 92)  # the paper has one ELC row and does not say which assumption
PAPER = {
    "noise_resilient": {"ls": (0.129, 0.115, 0.846, 84, 18), "cnn": (0.116, 0.097, 0.880, 88, 10),
                        "beamsnet_v1": (0.123, 0.110, 0.867, 86, 15), "deeponet": (0.105, 0.093, 0.907, 91, None)},
    "dvl_only": {"ls": (0.129, 0.115, 0.846, 84, 27), "cnn": (0.117, 0.100, 0.866, 87, 19),
                 "beamsnet_v2": (0.300, 0.258, -0.059, 78, 68), "deeponet": (0.096, 0.085, 0.905, 91, None)},
    "beam_recovery": {"elc-zero_sway": ELC_PAPER, "elc-last_velocity": ELC_PAPER,
                      "missbeamnet": (0.183, 0.153, 0.601, 62, 37), "deeponet": (0.108, 0.095, 0.886, 89, None)},
}
# Table 7: VRMSE_x, VRMSE_y, VRMSE_z, improvement over LS (%), per split.
PAPER_CV = {
    "S1": {"ls": (0.088, 0.090, 0.023, None), "beamsnet_v1": (0.082, 0.088, 0.021, 5),
           "deeponet": (0.070, 0.077, 0.017, 18)},
    "S2": {"ls": (0.088, 0.089, 0.023, None), "beamsnet_v1": (0.084, 0.084, 0.021, 4),
           "deeponet": (0.060, 0.062, 0.012, 31)},
    "S3": {"ls": (0.086, 0.087, 0.024, None), "beamsnet_v1": (0.081, 0.082, 0.021, 6),
           "deeponet": (0.071, 0.088, 0.011, 14)},
}
PAPER_CV_AVERAGE = {"beamsnet_v1": 5, "deeponet": 21}
PAPER_WINDOW = {2: 0.105, 10: 0.078}  # Fig. 5 text: best W = 10, 17 % below W = 2
LS_UNDEFINED = ("fewer than three beams at outage epochs: rank(H_p) < 3, so the reduced LS of eq. 13-14 "
                "has no unique solution")
EARTH_RADIUS = 6378137.0
CV_TEST = {"S1": (4, 5), "S2": (2, 3), "S3": (9, 10)}  # Table 6, the test trajectories of Fig. 6
# Tags that make two runs of one model different estimators (besides model, variant, split, window).
CONFIG_TAGS = ["pretrained", "frozen", "clip"]
# Beyond the paper: row order, scenarios, splits, and the targets per scenario: the test VRMSE
# against the LS of the same variant and split, or in m/s where LS is undefined (variant III).
BEYOND_ORDER = ["ls", "kf", "deeponet", "deeponet-ls", "deeponet-kf", "deeponet-kf-aug", "cnn-kf-aug"]
SCENARIOS = ["I", "II", "III"]
SPLITS = ["S1", "S2", "S3"]
TARGETS = {"I": ("ratio", 0.55), "II": ("ratio", 0.60), "III": ("vrmse", 0.085)}
NEEDS_LS = {"ls": LS_UNDEFINED, "deeponet-ls": f"a residual on LS, which is undefined here: {LS_UNDEFINED}"}


# ---------------------------------------------------------------- runs


def find_runs(study: str, cfg: DictConfig) -> pd.DataFrame:
    """The FINISHED runs of `study` (tag study=<study>) in the selected sweep, one row per run."""
    runs = mlflow.search_runs(experiment_names=[cfg.experiment_name], max_results=50000,
                              filter_string=f"tags.study = '{study}' and attributes.status = 'FINISHED'")
    if "tags.role" in runs:  # a sweep's parent run holds no estimator: its jobs are the rows
        runs = runs[runs["tags.role"].isna()]
    if runs.empty:
        return runs
    runs["tags.sweep_id"] = runs.get("tags.sweep_id", pd.Series("", index=runs.index)).fillna("")
    if cfg.sweep == "latest":
        # Newest sweep by its last run; single runs (no sweep) count only when there is no sweep at all.
        swept = runs[runs["tags.sweep_id"] != ""] if (runs["tags.sweep_id"] != "").any() else runs
        newest = swept.groupby("tags.sweep_id")["start_time"].max().idxmax()
        return runs[runs["tags.sweep_id"] == newest]
    if cfg.sweep == "all":
        return runs
    return runs[runs["tags.sweep_id"] == str(cfg.sweep)]


def aggregate(runs: pd.DataFrame, metrics: list[str], named: bool = True) -> pd.DataFrame:
    """Mean, std (over seeds, ddof 1; 0 for a single run) and n of each metric per estimator.

    named: the estimator's name says the window when one model ran at several (off where W is a column).
    """
    keys = ["model", "variant", "split", "window"] + [k for k in CONFIG_TAGS if f"tags.{k}" in runs]
    frame = runs.rename(columns=lambda c: c.removeprefix("tags.").removeprefix("metrics.test/"))
    frame["window"] = frame["window"].astype(int)
    grouped = frame.groupby(keys, dropna=False)[metrics]
    table = grouped.mean().add_suffix("_mean").join(grouped.std().fillna(0.0).add_suffix("_std"))
    table["n"] = grouped.size()
    table = table.reset_index()
    told_apart = [k for k in keys[1:] if k != "split" and (named or k != "window")]
    table["estimator"] = [label(row, table, told_apart) for _, row in table.iterrows()]
    rank = {m: i for i, m in enumerate(ORDER)}
    table["_order"] = table["model"].map(lambda m: rank.get(m, len(ORDER) - 1.5))  # unknown ones before DeepONet
    return table.sort_values(["split", "_order", "window"]).drop(columns="_order").reset_index(drop=True)


def label(row: pd.Series, table: pd.DataFrame, keys: list[str]) -> str:
    """The paper's name of an estimator, plus the keys that tell apart two rows of the same model."""
    name = f"DVL-DeepONet-{row['variant']}" if row["model"] == "deeponet" else NAMES.get(row["model"], row["model"])
    same = table[table["model"] == row["model"]]
    differing = [k for k in keys if same[k].nunique(dropna=False) > 1]
    return name + "".join(f" {k}={row[k]}" for k in differing)


# ---------------------------------------------------------------- tables


def comparison_table(study: str, runs: pd.DataFrame) -> pd.DataFrame:
    """Tables 3, 4, 5: metrics mean ± std over seeds, the paper's values, and DVL-DeepONet's VRMSE gain."""
    table = aggregate(runs, list(METRICS))
    variant, split = SETTING[study]
    paper = [PAPER[study].get(m) if (v, s) == (variant, split) else None
             for m, v, s in zip(table["model"], table["variant"], table["split"], strict=True)]
    for i, key in enumerate([*METRICS, "gain"]):
        table[f"{key}_paper"] = [p[i] if p and p[i] is not None else np.nan for p in paper]
    reference = [deeponet_reference(table, row) for _, row in table.iterrows()]
    # Gain of DVL-DeepONet over the row, from the means: (row - deeponet) / row x 100.
    table["gain"] = np.where(table["model"] == "deeponet", np.nan,
                             (table["vrmse_mean"] - reference) / table["vrmse_mean"] * 100)
    table["note"] = np.where(table["model"].str.startswith("elc-"),
                             "the paper's single ELC row is set beside both assumptions", "")
    if study == "beam_recovery" and not (table["model"] == "ls").any():
        undefined = {"estimator": NAMES["ls"], "model": "ls", "variant": variant, "split": split, "n": 0,
                     "note": f"undefined: {LS_UNDEFINED}"}
        table = pd.concat([pd.DataFrame([undefined]), table], ignore_index=True)
    return table


def deeponet_reference(table: pd.DataFrame, row: pd.Series) -> float:
    """The VRMSE of the DVL-DeepONet a row's gain is measured against: the same scenario and split, and the
    same window when DeepONet ran at several (NaN when there is no such DeepONet)."""
    same = table[(table["model"] == "deeponet") & (table["variant"] == row["variant"])
                 & (table["split"] == row["split"])]
    if same["window"].nunique() > 1:
        same = same[same["window"] == row["window"]]
    return float(same["vrmse_mean"].iloc[0]) if len(same) == 1 else np.nan


def comparison_display(table: pd.DataFrame) -> pd.DataFrame:
    """Tables 3-5 as text cells: 'mean ± std' with the paper's value in the next column."""
    rows = []
    for _, row in table.iterrows():
        undefined = str(row["note"]).startswith("undefined")
        cells = {"Estimator": row["estimator"], "n": "--" if undefined else str(int(row["n"]))}
        for key, name in METRICS.items():
            cells[name] = "undefined" if undefined else mean_std(row, key)
            cells[f"{name} paper"] = number(row.get(f"{key}_paper"), 0 if key == "vaf" else DIGITS[key])
        cells["VRMSE Gain (%)"] = "undefined" if undefined else number(row["gain"], 1)
        cells["Gain paper"] = number(row.get("gain_paper"), 0)
        rows.append(cells)
    return pd.DataFrame(rows)


def cross_validation_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Table 7: per split VRMSE_x/y/z mean ± std and the VRMSE improvement over LS, plus its average."""
    table = aggregate(runs, ["rmse_x", "rmse_y", "rmse_z", "vrmse"])
    ls = table[table["model"] == "ls"].groupby("split")["vrmse_mean"].first()
    # Improvement over the LS of the same split, from the means: (LS - row) / LS x 100.
    table["improvement"] = np.where(table["model"] == "ls", np.nan,
                                    (table["split"].map(ls) - table["vrmse_mean"]) / table["split"].map(ls) * 100)
    paper = [PAPER_CV.get(s, {}).get(m) if v == "I" else None
             for m, v, s in zip(table["model"], table["variant"], table["split"], strict=True)]
    for i, key in enumerate(["rmse_x", "rmse_y", "rmse_z", "improvement"]):
        table[f"{key}_paper"] = [p[i] if p and p[i] is not None else np.nan for p in paper]
    learned = table[table["model"] != "ls"]
    average = learned.groupby(["model", "estimator"], sort=False)["improvement"].mean().reset_index()
    average["split"] = "average"
    average["improvement_paper"] = average["model"].map(PAPER_CV_AVERAGE)
    return pd.concat([table, average], ignore_index=True)


def cross_validation_display(table: pd.DataFrame) -> pd.DataFrame:
    """Table 7 as text cells; the LS rows are the reference (N/A), the last rows the average improvement."""
    rows = []
    for _, row in table.iterrows():
        average = row["split"] == "average"
        cells = {"Split": "Avg." if average else row["split"], "Estimator": row["estimator"],
                 "n": "" if average else str(int(row["n"]))}
        for axis in "xyz":
            cells[f"VRMSE_{axis}"] = "" if average else mean_std(row, f"rmse_{axis}")
            cells[f"VRMSE_{axis} paper"] = "" if average else number(row[f"rmse_{axis}_paper"], 3)
        cells["Improvement over LS (%)"] = "N/A" if row["model"] == "ls" else number(row["improvement"], 1)
        cells["Improvement paper"] = "N/A" if row["model"] == "ls" else number(row["improvement_paper"], 0)
        rows.append(cells)
    return pd.DataFrame(rows)


def window_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Fig. 5 as a table: VRMSE mean ± std per window W and its change against W = 2."""
    table = aggregate(runs, ["vrmse"], named=False).sort_values("window").reset_index(drop=True)
    base = table.loc[table["window"] == 2, "vrmse_mean"]
    base = base.iloc[0] if len(base) else np.nan
    table["improvement_vs_w2"] = (base - table["vrmse_mean"]) / base * 100
    table["vrmse_paper"] = table["window"].map(PAPER_WINDOW)
    return table


def window_display(table: pd.DataFrame) -> pd.DataFrame:
    """Fig. 5's table as text cells."""
    return pd.DataFrame({
        "Estimator": table["estimator"], "W": table["window"].astype(str), "n": table["n"].astype(str),
        "VRMSE": [mean_std(row, "vrmse") for _, row in table.iterrows()],
        "VRMSE paper": [number(v, 3) for v in table["vrmse_paper"]],
        "vs W=2 (%)": [number(v, 1) for v in table["improvement_vs_w2"]],
    })


def window_note(table: pd.DataFrame) -> str:
    """The paper's reading of Fig. 5 beside the measured one."""
    best = table.loc[table["vrmse_mean"].idxmin()]
    return (f"Measured: best W = {best['window']} at {best['vrmse_mean']:.3f} m/s "
            f"({number(best['improvement_vs_w2'], 1)} % better than W = 2). "
            "Paper: best W = 10 at 0.078 m/s, 17 % better than W = 2 at 0.105 m/s.")


# ---------------------------------------------------------------- beyond the paper


def validation_minimum(runs: pd.DataFrame, cfg: DictConfig) -> pd.Series:
    """val/vrmse_best of each run: the score of the checkpoint ModelCheckpoint kept and tested (a resumed run
    carries its best from before the resume); runs logged before it existed: the minimum of their val/vrmse."""
    logged = runs.get("metrics.val/vrmse_best", pd.Series(np.nan, index=runs.index))
    client = MlflowClient(cfg.tracking_uri)
    values = [best if np.isfinite(best) else
              min((m.value for m in client.get_metric_history(run_id, "val/vrmse")), default=np.nan)
              for run_id, best in zip(runs["run_id"], logged.astype(float), strict=True)]
    return pd.Series(values, index=runs.index, dtype=float)


def beyond_label(row: pd.Series, table: pd.DataFrame) -> str:
    """label() told apart within the row's scenario only: the variant is a column of its own here."""
    keys = [k for k in ["window", *CONFIG_TAGS] if k in table]
    return label(row, table[table["variant"] == row["variant"]], keys)


def ensemble_vrmse(members: dict[str, pd.DataFrame], subset: str = "test") -> tuple[float, str]:
    """VRMSE (metrics.VRMSE) of the members' mean v_pred per (trajectory, t); (nan, why) if they do not align.

    Every member must hold the same rows: identical (trajectory, t, v_true), each (trajectory, t) once.
    """
    keys = ["trajectory", "t", *TRUE]
    frames = [f.sort_values(["trajectory", "t"]).reset_index(drop=True) for f in members.values()]
    first = frames[0]
    if first.duplicated(["trajectory", "t"]).any():
        return np.nan, f"a (trajectory, t) appears twice in the {subset} predictions"
    for seed, frame in zip(list(members)[1:], frames[1:], strict=True):
        if not frame[keys].equals(first[keys]):
            return np.nan, (f"seed {seed} has other {subset} rows (trajectory, t, v_true) than seed "
                            f"{list(members)[0]}: not the same {subset} epochs")
    mean = np.mean([f[PRED].to_numpy(dtype=np.float64) for f in frames], axis=0)
    metric = VRMSE()
    metric.update(torch.tensor(mean), torch.tensor(first[TRUE].to_numpy(dtype=np.float64)))
    return float(metric.compute()), ""


def logged_predictions(run_id: str, subset: str, tmp: str, cfg: DictConfig) -> pd.DataFrame | None:
    """A run's `<subset>_predictions.csv` (test or val) read from MLflow; None if the run has none."""
    try:
        local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=f"{subset}_predictions.csv",
                                                    dst_path=f"{tmp}/{subset}/{run_id}", tracking_uri=cfg.tracking_uri)
    except (OSError, MlflowException):
        return None
    return pd.read_csv(local)


def member_predictions(members: pd.DataFrame, subset: str, logged: str, name: str, tmp: str,
                       cfg: DictConfig) -> tuple[dict[int, pd.DataFrame], list[str]]:
    """Each member's `<subset>_predictions.csv` (test or val) by seed, checked against the metric the run logged."""
    predictions, notes = {}, []
    for run_id, seed, value in zip(members["run_id"], members["seed"], members[logged], strict=True):
        frame = logged_predictions(run_id, subset, tmp, cfg)
        if frame is None:
            notes.append(f"{name} seed {seed}: no {subset}_predictions.csv, left out of the {subset} ensemble.")
            continue
        predictions[seed] = frame
        alone, _ = ensemble_vrmse({seed: predictions[seed]}, subset)
        if not np.isclose(alone, value, rtol=1e-5, atol=1e-7):
            notes.append(f"{name} seed {seed}: its {subset} predictions give VRMSE {alone:.6f}, the run logged "
                         f"{value:.6f}.")
    return predictions, notes


def ensemble_rows(runs: pd.DataFrame, table: pd.DataFrame, cfg: DictConfig) -> tuple[pd.DataFrame, list[str]]:
    """A seed ensemble per learned estimator (variant, split, model, ...) with >= 2 seeds: the mean of the
    members' predictions, scored like one run on test and, where the members logged them, on validation.
    Returns the rows and notes on what was left out."""
    keys = ["model", "variant", "split", "window"] + [k for k in CONFIG_TAGS if f"tags.{k}" in runs]
    frame = runs.rename(columns=lambda c: c.removeprefix("tags."))
    frame["window"] = frame["window"].astype(int)
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for group, members in frame.groupby(keys, dropna=False, sort=False):
            if len(members) < 2:
                continue
            row = pd.Series(dict(zip(keys, group, strict=True)))
            name = f"{beyond_label(row, table)} {row['split']}"
            scores = {}
            for subset, logged in (("test", "metrics.test/vrmse"), ("val", "val_vrmse")):
                predictions, missing = member_predictions(members, subset, logged, name, tmp, cfg)
                notes += missing
                if subset == "test":
                    seeds = sorted(predictions)
                elif sorted(predictions) != seeds:
                    continue  # validation predictions of other members than on test: no validation score
                value, why = ensemble_vrmse(predictions, subset) if len(predictions) >= 2 else (np.nan, "")
                if why:
                    notes.append(f"{name}: no {subset} ensemble, {why}.")
                scores[subset] = value
            if np.isnan(scores["test"]):
                continue
            rows.append({**row, "base": beyond_label(row, table), "kind": "ensemble", "n": len(seeds),
                         "vrmse_mean": scores["test"], "val_vrmse_mean": scores.get("val", np.nan),
                         "note": f"mean v_pred of seeds {', '.join(map(str, seeds))}"})
    ensembles = pd.DataFrame(rows)
    if len(ensembles):  # one row per scenario and estimator: N as one number or a range over the splits
        size = ensembles.groupby(["variant", "base"])["n"].transform(lambda n: seeds_text(n))
        ensembles["estimator"] = ensembles["base"] + " ensemble (" + size + ")"
        ensembles = ensembles.drop(columns="base")
    return ensembles, notes


def beyond_table(runs: pd.DataFrame, cfg: DictConfig) -> tuple[pd.DataFrame, list[str]]:
    """Per scenario, estimator and split: test and validation VRMSE over seeds, seed ensembles, the ratio to the
    LS of the same variant and split, and whether the issue's target is met. Returns the rows and notes."""
    runs = runs.assign(val_vrmse=validation_minimum(runs, cfg))
    table = aggregate(runs, ["vrmse", "val_vrmse"])
    table["estimator"] = [beyond_label(row, table) for _, row in table.iterrows()]
    table["kind"] = "seeds"
    learned = runs["metrics.train/loss"].notna() if "metrics.train/loss" in runs else pd.Series(False, runs.index)
    ensembles, notes = ensemble_rows(runs[learned], table, cfg)
    undefined = [{"model": model, "variant": "III", "split": split, "estimator": NAMES[model], "kind": "seeds",
                  "n": 0, "note": f"undefined: {why}"}
                 for split in sorted(set(table.loc[table["variant"] == "III", "split"]))
                 for model, why in NEEDS_LS.items()
                 if (model == "ls" or (table["model"] == model).any())
                 and not ((table["model"] == model) & (table["variant"] == "III") & (table["split"] == split)).any()]
    table = pd.concat([table, ensembles, pd.DataFrame(undefined)], ignore_index=True)
    table["note"] = table["note"].fillna("") if "note" in table else ""
    ls = table[(table["model"] == "ls") & (table["kind"] == "seeds")].dropna(subset=["vrmse_mean"])
    ls = ls.set_index(["variant", "split"])["vrmse_mean"]
    reference = pd.Series([ls.get((v, s), np.nan) for v, s in zip(table["variant"], table["split"], strict=True)])
    table["ratio_ls"] = np.where(table["variant"] == "III", np.nan, table["vrmse_mean"] / reference)
    kind = table["variant"].map(lambda v: TARGETS.get(v, (None, np.nan))[0])
    threshold = table["variant"].map(lambda v: TARGETS.get(v, (None, np.nan))[1])
    value = table["ratio_ls"].where(kind == "ratio", table["vrmse_mean"])
    table["target"] = [target_text(v, ascii=True) for v in table["variant"]]
    table["target_met"] = pd.Series(value <= threshold, dtype="boolean").mask(value.isna() | threshold.isna())
    rank = {m: i for i, m in enumerate(BEYOND_ORDER)}
    order = pd.DataFrame({"v": table["variant"].map(lambda v: SCENARIOS.index(v) if v in SCENARIOS else 9),
                          "m": table["model"].map(lambda m: rank.get(m, len(BEYOND_ORDER))),
                          "k": table["kind"] == "ensemble", "e": table["estimator"], "s": table["split"]})
    table = table.loc[order.sort_values(["v", "m", "e", "k", "s"], kind="stable").index].reset_index(drop=True)
    return table, notes


def target_text(variant: str, ascii: bool = False) -> str:
    """The issue's target of a scenario, e.g. '≤ 0.55 × LS' (ascii: '<= 0.55 x LS'), '' where it sets none."""
    if variant not in TARGETS:
        return ""
    kind, value = TARGETS[variant]
    text = f"≤ {value:.2f} × LS" if kind == "ratio" else f"≤ {value:.3f} m/s"
    return text.replace("≤", "<=").replace("×", "x") if ascii else text


def beyond_splits(table: pd.DataFrame) -> list[str]:
    present = set(table["split"])
    return [s for s in SPLITS if s in present] + sorted(present - set(SPLITS))


def beyond_rows(table: pd.DataFrame):
    """(variant, estimator, its rows indexed by split, undefined) in the table's order."""
    for (variant, estimator), rows in table.groupby(["variant", "estimator"], sort=False):
        yield variant, estimator, rows.set_index("split"), rows["note"].str.startswith("undefined").all()


def beyond_display(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The test table (VRMSE and ratio to LS per split, target) and the validation table, as text cells."""
    splits = beyond_splits(table)
    test, validation = [], []
    for variant, estimator, rows, undefined in beyond_rows(table):
        cells = {"Scenario": variant, "Estimator": estimator}
        for split in splits:
            row = rows.loc[split] if split in rows.index else None
            if undefined:
                cells[f"{split} test VRMSE"] = cells[f"{split} ÷ LS"] = "undefined"
                continue
            if row is None:
                cells[f"{split} test VRMSE"] = cells[f"{split} ÷ LS"] = "--"
                continue
            if row["kind"] == "ensemble":
                cells[f"{split} test VRMSE"] = ensemble_cell(row, "vrmse")
            else:
                cells[f"{split} test VRMSE"] = f"{mean_std(row, 'vrmse')} ({int(row['n'])})"
            cells[f"{split} ÷ LS"] = ("undefined (no LS)" if variant == "III" else
                                      "1 (reference)" if row["model"] == "ls" else number(row["ratio_ls"], 2))
        cells[f"Target {target_text(variant) or '--'}"] = verdict(rows, splits, undefined)
        test.append(cells)
        cells = {"Scenario": variant, "Estimator": estimator}
        for split in splits:
            row = rows.loc[split] if split in rows.index else None
            cells[f"{split} val VRMSE"] = (
                "undefined" if undefined else "--" if row is None or pd.isna(row["val_vrmse_mean"]) else
                ensemble_cell(row, "val_vrmse") if row["kind"] == "ensemble" else
                f"{mean_std(row, 'val_vrmse')} ({int(row['n'])})")
        cells["Mean over splits"] = number(validation_score(rows, splits), 3)
        validation.append(cells)
    # The target column's name differs per scenario: one column, its cells say the target.
    test = pd.DataFrame(test)
    target_columns = [c for c in test if c.startswith("Target ")]
    test["Target met on every split"] = [
        next((row[c] if row[c] in ("undefined", "--") else f"{row[c]} ({c.removeprefix('Target ')})"
              for c in target_columns if pd.notna(row[c])), "--")
        for _, row in test.iterrows()]
    return test.drop(columns=target_columns), pd.DataFrame(validation)


def ensemble_cell(row: pd.Series, key: str) -> str:
    return f"{row[f'{key}_mean']:.3f} (ensemble of {int(row['n'])})"


def verdict(rows: pd.DataFrame, splits: list[str], undefined: bool) -> str:
    """'yes', 'no: S2, S3' (the splits that miss it) or 'undefined' for one estimator of one scenario."""
    if undefined:
        return "undefined"
    met = {s: rows.loc[s, "target_met"] for s in splits if s in rows.index}
    met = {s: None if pd.isna(m) else bool(m) for s, m in met.items()}
    if not any(m is not None for m in met.values()):
        return "--"
    missing = [s for s in splits if met.get(s) is None]
    failed = [s for s in splits if met.get(s) is False]
    if not missing and not failed:
        return "yes"
    return "no: " + ", ".join([*failed, *(f"{s} not scored" for s in missing)])


def validation_score(rows: pd.DataFrame, splits: list[str]) -> float:
    """Mean over the splits of the mean validation VRMSE; nan unless every split has one."""
    if "val_vrmse_mean" not in rows or not set(splits) <= set(rows.index):
        return np.nan
    values = rows.loc[splits, "val_vrmse_mean"]
    return np.nan if values.isna().any() else float(values.mean())


def beyond_notes(table: pd.DataFrame) -> list[str]:
    """Definitions, then per scenario who meets the issue's target and which estimator validation picks."""
    splits = beyond_splits(table)
    notes = [
        "Test VRMSE (m/s): mean ± std over seeds (n runs; std 0 when n = 1: LS and the Kalman filter are "
        "model-based and run once, seed 0). ÷ LS = mean test VRMSE / test VRMSE of least squares of the same "
        "variant and split. Under variant III least squares is undefined (" + LS_UNDEFINED + "), so there is "
        "no ratio and the absolute VRMSE is what counts.",
        "Ensemble (N): for every learned estimator with >= 2 seeds, the mean of the N members' v_pred per "
        "(trajectory, t) on identical rows (same trajectory, t, v_true in every member), scored with the "
        "same VRMSE (sqrt of the mean squared vector-error norm), on test and on validation (each member's "
        "kept checkpoint). One value per split: no std.",
        "Validation VRMSE (m/s): val/vrmse at the checkpoint each learned run kept (the minimum over its "
        "epochs), the single value of a model-based run (the Kalman filter tunes its process noise on "
        "these same validation trajectories) and an ensemble's from its members' validation predictions. "
        "Model selection uses only these numbers.",
    ]
    if splits != SPLITS:
        notes.append(f"These runs cover {', '.join(splits)}: 'every split' means these, not S1, S2, S3.")
    lines = []
    for variant in [v for v in SCENARIOS if v in set(table["variant"])]:
        scored = [(estimator, rows) for v, estimator, rows, undefined in beyond_rows(table)
                  if v == variant and not undefined]
        meeting = [e for e, rows in scored if verdict(rows, splits, False) == "yes"]
        line = (f"Scenario {variant}, target {target_text(variant)} on every split: "
                + (f"met by {', '.join(meeting)}." if meeting else "met by no estimator."))
        candidates = {e: validation_score(rows, splits) for e, rows in scored}
        candidates = {e: v for e, v in candidates.items() if pd.notna(v)}
        if candidates:
            best = min(candidates, key=candidates.get)
            rows = dict(scored)[best]
            tests = "; ".join(
                f"{s} {rows.loc[s, 'vrmse_mean']:.3f}"
                + ("" if variant == "III" or pd.isna(rows.loc[s, "ratio_ls"]) else
                   f" ({rows.loc[s, 'ratio_ls']:.2f} × LS)") for s in splits)
            line += (f" Chosen on validation: {best} (mean validation VRMSE over the splits "
                     f"{candidates[best]:.3f}); its test VRMSE: {tests}; target met on every split: "
                     f"{verdict(rows, splits, False)}.")
        lines.append(line)
    notes += lines
    notes.append("Reading the rows that meet a target off the test columns checks the issue's targets; it is "
                 "not model selection: picking the best row after seeing the test numbers fits the test set. "
                 "The estimator 'chosen on validation' is the honest pick, made from validation numbers alone.")
    return notes


def mean_std(row: pd.Series, key: str) -> str:
    """'mean ± std' over the seeds; the value alone for a single run, which has no spread to show."""
    mean = f"{row[f'{key}_mean']:.{DIGITS[key]}f}"
    return mean if row.get("n") == 1 else f"{mean} ± {row[f'{key}_std']:.{DIGITS[key]}f}"


def number(value, digits: int) -> str:
    return "--" if value is None or pd.isna(value) else f"{value:.{digits}f}"


# ---------------------------------------------------------------- writers


def markdown(frame: pd.DataFrame) -> str:
    """A GitHub Markdown table (no tabulate dependency)."""
    lines = ["| " + " | ".join(frame.columns) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def latex(frame: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs table environment of the text cells."""
    def tex(cell) -> str:
        text = str(cell)
        for old, new in [("%", r"\%"), ("_", r"\_"), ("&", r"\&"), ("#", r"\#"),
                         ("±", r"$\pm$"), ("R²", r"$R^2$")]:
            text = text.replace(old, new)
        return text

    body = [" & ".join(tex(v) for v in row) + r" \\" for row in frame.itertuples(index=False)]
    return "\n".join([
        r"\begin{table*}[htbp]", r"\centering", rf"\caption{{{tex(caption)}}}", rf"\label{{{label}}}",
        r"\footnotesize", rf"\begin{{tabular}}{{l{'c' * (len(frame.columns) - 1)}}}", r"\toprule",
        " & ".join(tex(c) for c in frame.columns) + r" \\", r"\midrule", *body, r"\bottomrule",
        r"\end{tabular}", r"\end{table*}", "",
    ])


def tidy(table: pd.DataFrame) -> pd.DataFrame:
    """CSV columns: who (split, estimator, tags, n), then per quantity its mean, std, value, paper; the note last."""
    def part(column: str) -> tuple[str, str]:
        suffix = next((s for s in ("_mean", "_std", "_paper") if column.endswith(s)), "")
        return column.removesuffix(suffix), suffix

    first = [c for c in ["split", "estimator", "model", "variant", "window", *CONFIG_TAGS, "kind", "n"] if c in table]
    rest = [c for c in table if c not in first and c != "note"]
    quantities = list(dict.fromkeys(part(c)[0] for c in rest))
    rest.sort(key=lambda c: (quantities.index(part(c)[0]), ["_mean", "_std", "", "_paper"].index(part(c)[1])))
    integers = {c: "Int64" for c in ("window", "n") if c in table}  # integers that may be empty
    return table[first + rest + (["note"] if "note" in table else [])].astype(integers)


def write_table(folder: Path, numbers: pd.DataFrame, cells: pd.DataFrame, title: str, notes: list[str],
                study: str, more: list[tuple[str, pd.DataFrame]] = ()) -> tuple[list[Path], str]:
    """table.csv (numbers), table.md and table.tex (text cells) in folder; returns the files and the Markdown.

    more: further (title, text cells) tables of the same numbers, after the first one in table.md and .tex.
    """
    folder.mkdir(parents=True, exist_ok=True)
    tidy(numbers).to_csv(folder / "table.csv", index=False)
    tables = [f"### {name}\n\n{markdown(extra)}" for name, extra in more]
    text = "\n\n".join([f"## {title}", markdown(cells), *tables, *notes]) + "\n"
    (folder / "table.md").write_text(text)
    (folder / "table.tex").write_text("\n".join([latex(cells, title, f"tab:report_{study}")] + [
        latex(extra, name, f"tab:report_{study}_{i}") for i, (name, extra) in enumerate(more, 2)]))
    return [folder / f"table.{ext}" for ext in ("csv", "md", "tex")], text


# ---------------------------------------------------------------- figures


def window_figure(table: pd.DataFrame, path: Path) -> Path:
    """Fig. 5: VRMSE against W, mean ± std over seeds, with the paper's two reported points."""
    fig, ax = plt.subplots(figsize=(6, 3.6), layout="constrained")
    ax.errorbar(table["window"], table["vrmse_mean"], yerr=table["vrmse_std"], marker="o", capsize=3,
                label=f"measured: mean ± std over {seeds_text(table['n'])} seeds")
    ax.plot(list(PAPER_WINDOW), list(PAPER_WINDOW.values()), "x", color="C3", ms=9, mew=2, label="paper (text)")
    ax.set(xlabel="window W [DVL epochs]", ylabel="VRMSE [m/s]", xticks=table["window"],
           title="Fig. 5: DVL-DeepONet-I, VRMSE against window size (S1)")
    ax.grid(alpha=0.3)
    ax.legend()
    return save(fig, path)


def beyond_figure(table: pd.DataFrame, path: Path) -> Path:
    """Test VRMSE per split and estimator (mean ± std over seeds; ensembles hollow), one panel per scenario,
    LS as the reference dash where it is defined, and the issue's target."""
    splits = beyond_splits(table)
    variants = [v for v in SCENARIOS if v in set(table["variant"])]
    x = np.arange(len(splits))
    fig, axes = plt.subplots(1, len(variants), figsize=(5.4 * len(variants), 5.2), layout="constrained",
                             squeeze=False)
    colours = {m: f"C{i}" for i, m in enumerate(dict.fromkeys([*BEYOND_ORDER, *table["model"]]))}
    for ax, variant in zip(axes[0], variants, strict=True):
        shown = [(e, rows) for v, e, rows, undefined in beyond_rows(table)
                 if v == variant and not undefined and not (rows["model"] == "ls").all()]
        width = 0.8 / max(len(shown), 1)
        for i, (estimator, rows) in enumerate(shown):
            rows = rows.reindex(splits)
            ensemble = (rows["kind"] == "ensemble").any()
            model = rows["model"].dropna().iloc[0]
            ax.errorbar(x - 0.4 + width * (i + 0.5), rows["vrmse_mean"],
                        yerr=None if ensemble else rows["vrmse_std"], fmt="D" if ensemble else "o",
                        mfc="none" if ensemble else colours[model], color=colours[model], capsize=3, ms=6,
                        label=estimator)
        ls = table[(table["variant"] == variant) & (table["model"] == "ls") & (table["kind"] == "seeds")]
        ls = ls.dropna(subset=["vrmse_mean"]).set_index("split")["vrmse_mean"].reindex(splits)
        kind, threshold = TARGETS.get(variant, (None, np.nan))
        if ls.notna().any():
            ax.hlines(ls, x - 0.45, x + 0.45, colors="k", linestyles="--", label=f"{NAMES['ls']} (reference)")
        if kind == "ratio" and ls.notna().any():
            ax.hlines(ls * threshold, x - 0.45, x + 0.45, colors="C3", linestyles=":",
                      label=f"target {target_text(variant)}")
        elif kind == "vrmse":
            ax.axhline(threshold, color="C3", ls=":", label=f"target {target_text(variant)}")
        if variant == "III" or ls.isna().all():
            ax.text(0.02, 0.98, "LS undefined (rank(H_p) < 3 at outages)" if variant == "III" else "no LS runs",
                    transform=ax.transAxes, va="top", fontsize="small")
        ax.set(xticks=x, xticklabels=splits, xlabel="split", ylabel="test VRMSE [m/s]", title=f"Scenario {variant}")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.suptitle("Beyond the paper: test VRMSE per split (mean ± std over seeds; hollow: seed ensemble)")
    return save(fig, path)


def vae_figure(runs: pd.DataFrame, cfg: DictConfig, path: Path) -> Path | None:
    """Fig. 4: VAE over time of each test trajectory (T4, T5), mean ± std band over the DVL-DeepONet-I seeds."""
    chosen = runs[(runs["tags.model"] == "deeponet") & (runs["tags.variant"] == "I")]
    frames = []
    with tempfile.TemporaryDirectory() as tmp:
        for run_id, seed in zip(chosen["run_id"], chosen["tags.seed"], strict=True):
            frame = logged_predictions(run_id, "test", tmp, cfg)
            if frame is None:
                print(f"note: run {run_id} has no test_predictions.csv; left out of Fig. 4")
                continue
            frames.append(frame.assign(vae=vae(frame), seed=seed)[["trajectory", "t", "seed", "vae"]])
    if not frames:
        print("note: no DVL-DeepONet-I predictions to draw Fig. 4 from")
        return None
    stats = pd.concat(frames).groupby(["trajectory", "t"])["vae"].agg(["mean", "std", "count"]).reset_index()
    trajectories = sorted(stats["trajectory"].unique())
    fig, axes = plt.subplots(1, len(trajectories), figsize=(6 * len(trajectories), 3.4), sharey=True,
                             layout="constrained", squeeze=False)
    for ax, traj in zip(axes[0], trajectories, strict=True):
        rows = stats[stats["trajectory"] == traj]
        std = rows["std"].fillna(0.0)  # one seed: no spread to show
        ax.plot(rows["t"], rows["mean"], lw=1.0, label=f"mean over {rows['count'].max()} seeds")
        # VAE is a norm: the band stops at zero.
        ax.fill_between(rows["t"], (rows["mean"] - std).clip(lower=0), rows["mean"] + std, alpha=0.3, label="± std")
        ax.set(xlabel="time [s]", title=f"Test trajectory T{traj}")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("VAE [m/s]")
    axes[0][0].legend(loc="upper right")
    fig.suptitle("Fig. 4: velocity error of DVL-DeepONet-I (split S1)")
    return save(fig, path)


def trajectory_maps(cfg: DictConfig, folder: Path) -> list[Path]:
    """Figs. 3 and 6: top views (east vs north, m) of all 13 trajectories and of the six test ones of S1-S3."""
    root = Path(cfg.data_root) if cfg.data_root else default_root()
    try:
        tracks = {i: local_plane(t.gt) for i, t in load_trajectories(root, range(1, 14), cfg.cache_dir).items()}
    except DataError as err:  # the maps are optional: a report of runs needs no data
        print(f"note: trajectory maps (Figs. 3, 6) skipped: {err}")
        return []
    split_of = {i: s for s, ids in CV_TEST.items() for i in ids}
    all_ids = list(tracks)
    test_ids = [i for ids in CV_TEST.values() for i in ids]
    return [
        save(map_grid(tracks, all_ids, 5, "Fig. 3: top view of the 13 A-KIT trajectories", {}),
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


def seeds_text(n: pd.Series) -> str:
    return str(n.min()) if n.min() == n.max() else f"{n.min()}-{n.max()}"


def save(fig: plt.Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- one study, all studies


def report_study(study: str, runs: pd.DataFrame, cfg: DictConfig) -> tuple[list[Path], str]:
    """Table and figures of one study into OUT_DIR/<study>/; returns the files and the table's Markdown."""
    folder = Path(cfg.out_dir) / study
    sweeps = ", ".join(sorted(set(runs["tags.sweep_id"]) - {""})) or "(single runs)"
    source = f"{len(runs)} FINISHED MLflow runs (tag study={study}), sweep: {sweeps}."
    figures, more = [], []
    common = ("Mean ± std over seeds (std 0 when n = 1: the model-based estimators have one run); "
              "'paper' columns: the published value, '--' where it has none.")
    if study == "beyond":
        numbers, problems = beyond_table(runs, cfg)
        cells, validation = beyond_display(numbers)
        more = [("Validation VRMSE per split (model selection uses these only)", validation)]
        notes, common = [*beyond_notes(numbers), *problems], None
        figures.append(beyond_figure(numbers, folder / "fig_beyond.png"))
    elif study == "cross_validation":
        numbers = cross_validation_table(runs)
        cells = cross_validation_display(numbers)
        notes = ["Improvement over LS (%) = (LS − row) / LS × 100 from the test VRMSE means of the same split."]
    elif study == "window_ablation":
        numbers = window_table(runs)
        cells = window_display(numbers)
        notes = [window_note(numbers), "vs W=2 (%) = (VRMSE(W=2) − VRMSE(W)) / VRMSE(W=2) × 100, from the means."]
        figures.append(window_figure(numbers, folder / "fig5_window.png"))
    else:
        numbers = comparison_table(study, runs)
        cells = comparison_display(numbers)
        notes = ["VRMSE Gain (%) = (row − DVL-DeepONet) / row × 100, from the VRMSE means."]
        notes += [f"{r.estimator}: {r.note}." for r in numbers.itertuples() if r.note]
        if study == "noise_resilient":
            figures.append(vae_figure(runs, cfg, folder / "fig4_vae_T4_T5.png"))
    notes = [*([common] if common else []), *notes, source]
    notes += [f"![{f.stem}]({f.name})" for f in figures if f]
    files, text = write_table(folder, numbers, cells, TITLES[study], notes, study, more)
    return files + [f for f in figures if f], text


def log_report(study: str, files: list[Path], sweeps: dict[str, str], cfg: DictConfig) -> str:
    """One MLflow run `report-<study>` holding every file written, so the report shows in the UI."""
    # Its own experiment: reports hold tables, not metrics, and would clutter the training runs' table.
    experiment_id = prepare_store(cfg.tracking_uri, f"{cfg.experiment_name}-reports")
    tags = {"study": "report", "reported_study": study, "sweep": str(cfg.sweep), MLFLOW_GIT_COMMIT: git_commit(),
            **process_tags(),
            "mlflow.note.content": f"Tables and figures of {study} from the runs of experiment {cfg.experiment_name}"}
    with mlflow.start_run(experiment_id=experiment_id, run_name=f"report-{study}", tags=tags) as run:
        mlflow.log_params({f"sweep_id/{s}": v for s, v in sweeps.items()})
        for path in files:
            parent = path.parent.relative_to(cfg.out_dir).as_posix()
            mlflow.log_artifact(str(path), None if parent == "." else parent)
        return run.info.run_id


def report(cfg: DictConfig) -> list[Path]:
    """Every table and figure of cfg.study (or of every study with runs), logged as one MLflow run."""
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # keep the printed report readable
    if cfg.study != "all" and cfg.study not in STUDIES:
        raise UserError(f"unknown study {cfg.study!r}; choose one of {', '.join(STUDIES)} or all")
    cfg.tracking_uri = cfg.tracking_uri or mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(cfg.tracking_uri)
    studies = STUDIES if cfg.study == "all" else (cfg.study,)
    files, texts, sweeps = [], [], {}
    for study in studies:
        runs = find_runs(study, cfg)
        if runs.empty:
            if cfg.study != "all":
                raise UserError(f"no FINISHED runs with tag study={study} (sweep={cfg.sweep}) in experiment "
                                f"{cfg.experiment_name!r} of {cfg.tracking_uri}; run `python -m dvl_deeponet.run -m "
                                f"experiment={study}` first, or pass tracking_uri=...")
            print(f"note: no runs of {study} in {cfg.tracking_uri}; left out of the report")
            continue
        sweeps[study] = ",".join(sorted(set(runs["tags.sweep_id"]))) or "-"
        study_files, text = report_study(study, runs, cfg)
        files += study_files
        # The summary README sits one folder above the table: its figure links need the study's folder.
        texts.append("\n".join(f"![{line[2:].replace('](', f']({study}/', 1)}" if line.startswith("![") else line
                               for line in text.splitlines()))
    if not texts:
        raise UserError(f"no FINISHED runs of any study in experiment {cfg.experiment_name!r} of {cfg.tracking_uri}")
    files += trajectory_maps(cfg, Path(cfg.out_dir) / "figures")
    if cfg.study == "all":
        summary = Path(cfg.out_dir) / "README.md"
        maps = [f"![{f.stem}]({f.relative_to(cfg.out_dir).as_posix()})" for f in files if f.parent.name == "figures"]
        summary.write_text("\n\n".join(["# DVL-DeepONet report: every study", *texts, *maps]) + "\n")
        files.append(summary)
    run_id = log_report(cfg.study, files, sweeps, cfg)
    print(f"\nReport of {cfg.study}: {len(files)} files under {Path(cfg.out_dir).resolve()}")
    for path in files:
        print(f"  {path}")
    print(f"MLflow run {run_id} (report-{cfg.study}, experiment {cfg.experiment_name}-reports) in {cfg.tracking_uri}")
    return files


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="report")
def main(cfg: DictConfig) -> None:
    try:
        report(cfg)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
