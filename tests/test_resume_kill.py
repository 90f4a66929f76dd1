"""kill -9 in the middle of a training: last.ckpt (written every 10 epochs) resumes it, and the resumed run keeps
and tests what the uninterrupted run of the same config keeps and tests; the best epoch seen before the kill,
kept in memory, is in last.ckpt.

Real `python -m dvl_deeponet.run` processes, as in test_lifecycle (its fixture and helpers).
"""

from __future__ import annotations

import signal

import pytest
import test_lifecycle
import torch
from helpers import runs_in
from mlflow.tracking import MlflowClient
from test_lifecycle import finish, saved_epoch, steps, store, wait_for_epoch

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

EPOCHS = 25
start = test_lifecycle.start  # its fixture: the processes, their logs, killed if a test fails


def history(uri: str, run, key: str = "val/vrmse") -> dict[int, float]:
    return {m.step: m.value for m in MlflowClient(uri).get_metric_history(run.info.run_id, key)}


def kept_file(folder) -> tuple[str, dict]:
    [path] = folder.glob("checkpoints/best-*.ckpt")
    return path.name, torch.load(path, weights_only=True)


# The default selection (lowest val/vrmse, kept late in the run, after the kill), and one that keeps an epoch
# before the kill (the highest val/vrmse: the first epochs'), whose weights only last.ckpt holds then.
@pytest.mark.parametrize("selection", [(), ("callbacks.best.mode=max",)], ids=["lowest", "highest"])
def test_a_killed_run_resumes_from_last_ckpt_and_keeps_what_the_uninterrupted_run_keeps(start, tmp_path, selection):
    common = (f"trainer.max_epochs={EPOCHS}", *selection)
    full = start("full", *common, f"hydra.run.dir={tmp_path}/full")
    killed = start("killed", *common, f"hydra.run.dir={tmp_path}/killed")
    last = tmp_path / "killed" / "checkpoints" / "last.ckpt"
    wait_for_epoch(killed, last, 9)  # its first write
    killed.send_signal(signal.SIGKILL)
    assert finish(killed) == 128 + signal.SIGKILL
    assert finish(full) == 0
    saved = torch.load(last, weights_only=True)
    assert saved["epoch"] == 9
    assert not list(last.parent.glob("best-*.ckpt"))  # the best epoch was kept in memory: lost with the process,
    [best] = [s for key, s in saved["callbacks"].items() if key.startswith("BestCheckpoint")]  # but in last.ckpt
    uri = store(tmp_path)
    runs = {r.data.tags["pid"]: r for r in runs_in(uri)}
    full_run, killed_run = runs[str(full.pid)], runs[str(killed.pid)]
    seen = history(uri, full_run)
    better = (lambda a, b: a > b) if selection else (lambda a, b: a < b)
    expected = 0
    for epoch in range(1, 10):  # strictly better: the first of equal scores
        expected = epoch if better(seen[epoch], seen[expected]) else expected
    assert best["best_epoch"] == expected
    assert best["kept"]["epoch"] == best["best_epoch"]
    # What the kill lost, at most every_n_epochs. The store holds every epoch before the checkpoint's
    # (training.record.MetricsStored); that epoch's own metrics follow it by milliseconds, which a kill may cut.
    lost = max(steps(uri, killed_run, "val/vrmse")) - saved["epoch"]
    assert -1 <= lost <= 10

    resumed = start("resumed", *common, f"ckpt_path={last}", f"hydra.run.dir={tmp_path}/resumed")
    assert finish(resumed) == 0
    [again] = [r for r in runs_in(uri) if r.data.tags["pid"] == str(resumed.pid)]
    assert again.info.status == "FINISHED" and again.data.tags["resumed_from"] == str(last)
    assert steps(uri, again, "val/vrmse") == list(range(10, EPOCHS))  # on from the last written epoch
    assert history(uri, again) == {e: v for e, v in seen.items() if e >= 10}  # as the uninterrupted run went on
    assert saved_epoch(last) == EPOCHS - 1
    # the same epoch kept (its checkpoint beside last.ckpt, the folder resumed into), weights and test scores
    (name, kept), (full_name, full_kept) = kept_file(tmp_path / "killed"), kept_file(tmp_path / "full")
    assert name == full_name and kept["epoch"] == full_kept["epoch"]
    assert all(torch.equal(v, full_kept["state_dict"][k]) for k, v in kept["state_dict"].items())
    scores = {run.info.run_id: {k: v for k, v in run.data.metrics.items() if k.startswith("test/")}
              for run in (full_run, again)}
    assert scores[again.info.run_id] == scores[full_run.info.run_id] and scores[again.info.run_id]
    assert again.data.metrics["val/vrmse_best"] == full_run.data.metrics["val/vrmse_best"]
