"""Snapshot a small study's results, to show that a refactoring changed no number.

    python experiments/behaviour_snapshot.py run OUT_DIR        # train the study into OUT_DIR, write snapshot.json
    python experiments/behaviour_snapshot.py compare A.json B.json   # exit 1 unless both are identical

The study: every estimator family (learned, model-based, residual, gated, DVL-only, missing beams, a
vectorized seed pair), splits S1 and S2, seeds 0 and 1, two epochs each, into a SQLite store of its own. The
snapshot keys each run by its tags (model, variant, split, seed, ...) and keeps every metric and the SHA-256 of
its predictions CSVs: two snapshots are equal only if every byte is.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

from mlflow.tracking import MlflowClient

# (models, variant, overrides): each family where it serves; members=2 trains seeds 0 and 1 as one vectorized model.
GROUPS = [
    ("ls,kf,cnn,beamsnet_v1,deeponet,deeponet_ls,deeponet_kf_aug,deeponet_gate", "I", ["seed=0,1", "study=snapshot"]),
    ("beamsnet_v2,deeponet", "II", ["seed=0,1", "study=snapshot"]),
    ("elc,missbeamnet,deeponet_beam_gate", "III", ["seed=0,1", "study=snapshot"]),
    ("deeponet,cnn", "I", ["seed=0", "members=2", "study=snapshot-members"]),
]
# The tags that name a run of the study; its other tags are compared (MLflow's own, with a dot, and those that
# differ between two runs of one job are left out), but a tag that was added or changed is reported, not failed.
KEY = ("study", "model", "variant", "split", "window", "seed", "safeguard", "pretrained", "frozen", "clip", "attitude")
VOLATILE = {"sweep_id", "host", "pid", "pid_start", "members"}
COMMON = ["split=S1,S2", "trainer.max_epochs=2", "trainer.enable_progress_bar=false", "hydra/launcher=basic"]


def run(out: Path) -> None:
    """Train the study into `out` and write out/snapshot.json."""
    out.mkdir(parents=True, exist_ok=True)
    uri = f"sqlite:///{out.resolve()}/mlflow.db"
    for i, (models, variant, overrides) in enumerate(GROUPS):
        subprocess.run([sys.executable, "-m", "dvl_deeponet.run", "-m", f"model={models}", f"variant={variant}",
                        *COMMON, *overrides, f"logger.mlflow.tracking_uri={uri}",
                        f"hydra.sweep.dir={out}/multirun-{i}"],
                       check=True, env=os.environ | {"PYTHONHASHSEED": "0"})
    (out / "snapshot.json").write_text(json.dumps(snapshot(uri), indent=1, sort_keys=True))


def snapshot(uri: str) -> dict[str, dict]:
    """Every trained run of the store: its metrics and the SHA-256 of each CSV artifact, keyed by model/split/seed."""
    client = MlflowClient(uri)
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()], "tags.study LIKE 'snapshot%'",
                              max_results=1000)
    result = {}
    for r in runs:
        if r.data.tags.get("role") == "sweep":  # a multirun's parent: no estimator, its jobs.csv holds wall times
            continue
        tags = r.data.tags
        key = ",".join(f"{k}={tags[k]}" for k in KEY if k in tags)
        other = {k: v for k, v in tags.items() if k not in (*KEY, *VOLATILE) and "." not in k}
        metrics = {k: v for k, v in r.data.metrics.items() if not k.startswith("time/")}  # wall clock differs
        folder = Path(client.download_artifacts(r.info.run_id, ""))
        digests = {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
                   for p in sorted(folder.rglob("*.csv"))}
        result[key] = {"status": r.info.status, "metrics": metrics, "csv": digests, "tags": other}
    return result


def compare(a: Path, b: Path) -> int:
    """0 when both snapshots hold the same runs with the same status, metrics and CSV bytes; else 1. Every
    difference is printed, tags too (added tags are no failure)."""
    first, second = json.loads(a.read_text()), json.loads(b.read_text())
    differences = [f"only in {a}: {k}" for k in first.keys() - second.keys()]
    differences += [f"only in {b}: {k}" for k in second.keys() - first.keys()]
    for key in sorted(first.keys() & second.keys()):
        for part in ("status", "metrics", "csv"):
            x, y = first[key][part], second[key][part]
            if x != y:
                changed = sorted(k for k in x.keys() | y.keys() if x.get(k) != y.get(k)) if isinstance(x, dict) else ""
                differences.append(f"{key}: {part} differ {changed}")
    tags = sorted({f"{k}: {first[r]['tags'].get(k)} -> {second[r]['tags'].get(k)}"
                   for r in first.keys() & second.keys() for k in first[r]["tags"].keys() | second[r]["tags"].keys()
                   if first[r]["tags"].get(k) != second[r]["tags"].get(k)}, key=len)
    print("\n".join(differences) or f"identical: {len(first)} runs, their status, every metric and CSV byte")
    print(f"tags that differ ({len(tags)} values):", *tags[:40], sep="\n  ")
    return 1 if differences else 0


if __name__ == "__main__":
    command, *paths = sys.argv[1:]
    if command == "run":
        run(Path(paths[0]))
    else:
        sys.exit(compare(Path(paths[0]), Path(paths[1])))
