"""The suite's shared stores (conftest.py): what one xdist worker builds the others read, and a copy of the canonical
store is a store of its own, whose artifacts are its own."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import CANONICAL_RUNS, built_once, copy_store, subset
from helpers import runs_in
from mlflow.tracking import MlflowClient

from dvl_deeponet.inference.loading import TrainedEstimator


def test_what_is_built_once_is_read_after_and_a_failed_build_is_not_tried_again(tmp_path):
    built = []

    def build(folder: Path) -> dict:
        built.append(folder)
        (folder / "made").write_text("once")
        return {"builds": len(built)}

    assert built_once(tmp_path / "store", build) == {"builds": 1}
    assert built_once(tmp_path / "store", build) == {"builds": 1} and len(built) == 1

    def broken(folder: Path) -> dict:
        raise RuntimeError("the first worker's error")

    with pytest.raises(RuntimeError, match="the first worker's error"):
        built_once(tmp_path / "broken", broken)
    with pytest.raises(pytest.fail.Exception, match="building .*broken failed .RuntimeError."):
        built_once(tmp_path / "broken", build)  # another worker: one line, no second build
    assert len(built) == 1


def test_the_canonical_store_holds_its_runs_finished(canonical_store):
    uri, ids, folder = canonical_store
    assert set(ids) == set(CANONICAL_RUNS) and uri == f"sqlite:///{folder}/mlflow.db"
    assert {r.info.run_id: r.info.status for r in runs_in(uri)} == {i: "FINISHED" for i in ids.values()}
    assert subset(canonical_store, {"II": "ls-II"}) == (uri, {"II": ids["ls-II"]}, folder)


def test_a_copied_store_reads_and_writes_its_own_artifacts(canonical_store, tmp_path):
    uri, ids, folder = canonical_store
    MlflowClient(uri).download_artifacts(ids["ls"], "config.yaml", str(tmp_path))  # MLflow caches the run's repository
    copy_uri, copy_ids, copy = copy_store(canonical_store, tmp_path / "copy")
    assert copy_ids == ids and copy_uri == f"sqlite:///{copy}/mlflow.db"
    client = MlflowClient(copy_uri)
    run = client.get_run(ids["ls"])
    assert run.info.artifact_uri.startswith(f"{copy}/")
    models = client.search_logged_models([run.info.experiment_id])
    assert len(models) == len(ids) and all(m.artifact_location.startswith(f"{copy}/") for m in models)
    (tmp_path / "note.txt").write_text("the copy's")
    client.log_artifact(ids["ls"], str(tmp_path / "note.txt"))
    relative = Path(run.info.artifact_uri).relative_to(copy)
    assert (copy / relative / "note.txt").is_file() and not (folder / relative / "note.txt").exists()
    copied = TrainedEstimator.from_run(ids["I"], copy_uri)
    assert copied.config == TrainedEstimator.from_run(ids["I"], uri).config
