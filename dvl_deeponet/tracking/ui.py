"""What the MLflow UI opens on: the experiments' descriptions, a runs view on the numbers to compare, the compare
page's axes, the links (in the UI's model-training mode).

MLflow 3's runs table shows no metric column until one is chosen, and it offers a view to share: an experiment
tag `mlflow.sharedViewState.<key>` holding the table's state (columns, sort), opened by the link
`#/experiments/<id>/runs?viewStateShareKey=<key>`. Every training experiment gets one (RUNS_VIEW), and every run
prints its link.
"""

from __future__ import annotations

import json
import re
from urllib.parse import urlparse

VIEW_KEY = "dvl-deeponet-runs"  # the share key of the runs view; any string the URL carries as it is
VIEW_TAG = f"mlflow.sharedViewState.{VIEW_KEY}"
NOTE_TAG = "mlflow.note.content"  # an experiment's (and a run's) description in the UI
UI_URL = "http://127.0.0.1:5000"  # where `mlflow ui` (make ui) serves a local store by default
# MLflow 3's UI opens in its GenAI mode (traces, prompts, agents in the menus); a link with this query opens its
# model-training mode: runs, models and the model registry.
TRAINING_MODE = "workflowType=machine_learning"

# The numbers to compare first: the kept checkpoint's validation VRMSE (what selection reads, the sort key), the
# test VRMSE, the drift score's ratio to LS on validation and test, the kept epoch and the run's time.
COMPARED = ["val/vrmse_best", "test/vrmse", "val/nav/drift_ratio", "test/nav/drift_ratio", "val/best_epoch",
            "time/run_s"]
# What a run is (compare_params) beside its numbers: runs of several splits or estimators in one table.
IDENTITY = ["Estimator", "Scenario", "Split"]
COLUMNS = [*(f"params.`{key}`" for key in IDENTITY), *(f"metrics.`{key}`" for key in COMPARED), "tags.`study`"]
# In this order (the table sorts metric columns by name otherwise), after the run's name and start.
ORDER = ["attributes.`Run Name`", "attributes.`Created`", *COLUMNS, "attributes.`Duration`"]
RUNS_VIEW = {"orderByKey": "metrics.`val/vrmse_best`", "orderByAsc": True, "selectedColumns": COLUMNS,
             "columnOrder": ORDER}

TRAINING_NOTE = (
    "Training runs of dvl-deeponet: one run per estimator, scenario (I, II, III), split and seed, named "
    "after what it is, e.g. III-deeponet-S2-W2-s0; a multirun (a study) is a parent run (tag role=sweep) with its jobs "
    "as child runs. Compare runs on val/vrmse_best, the kept checkpoint's validation VRMSE (m/s): it is what every "
    "choice reads. test/vrmse is the same checkpoint on the test trajectories, test/nav/drift_ratio the position "
    "drift its velocity error integrates to, ÷ least squares' on the same noise draws. The view "
    f"?viewStateShareKey={VIEW_KEY} opens the runs table on these columns."
)
REPORTS_NOTE = ("Reports of dvl-deeponet: one run per `python -m dvl_deeponet.report study=...`, holding the "
                "paper's tables and figures (Markdown, CSV, LaTeX, PNG) made from the training runs.")


def compared_first(metrics: dict[str, float]) -> dict[str, float]:
    """`metrics` with the COMPARED ones first. A run's metrics keep the order they were first written in, and
    MLflow's compare page (runs selected, "Compare") plots the first one the runs share: val/vrmse_best."""
    return {k: metrics[k] for k in COMPARED if k in metrics} | metrics


def compare_params(cfg, name_parts: list[str]) -> dict[str, str]:
    """What a run is, in the words of its name, as the params MLflow's compare page plots first: its
    parallel-coordinates plot opens on the first three params that differ, sorted by name, and capitalized names
    sort before every config key. So compared runs open on what their names differ in: estimator, scenario,
    split, window, seed, and each override the name holds (runspec.name_parts: `max_epochs=20` is `Max_epochs`).

    Args:
        cfg: the run's config.
        name_parts: its name's parts (runspec.name_parts): the run spec's name, then `key=value` overrides.
    """
    params = {"Estimator": str(cfg.model.name), "Scenario": str(cfg.variant.name), "Split": str(cfg.split.name),
              "Window": str(cfg.data.window), "Seed": str(cfg.seed)}
    for part in name_parts[1:]:
        key, _, value = part.partition("=")
        params[key.capitalize()] = value
    return params


def model_name(run_name: str) -> str:
    """A run's model's name in MLflow: the run's name (e.g. III-deeponet-S2-W2-s0), with '_' for each character a
    logged model's name may not hold (/ : . % " ', e.g. lr=0_001)."""
    return re.sub(r"""[/:.%"']""", "_", run_name) or "model"


def training_tags() -> dict[str, str]:
    """The tags of a training experiment: its description and the runs view."""
    return {NOTE_TAG: TRAINING_NOTE, VIEW_TAG: json.dumps(RUNS_VIEW)}


def reports_tags() -> dict[str, str]:
    """The tags of the reports' experiment: its description."""
    return {NOTE_TAG: REPORTS_NOTE}


def is_server(tracking_uri: str) -> bool:
    """Whether the store is a tracking server, which serves its own UI (else a local store, `mlflow ui` serves it)."""
    return urlparse(tracking_uri).scheme in ("http", "https")


def ui_base(tracking_uri: str) -> str:
    """The UI's address for a store: a tracking server's own, else where `mlflow ui` serves it by default."""
    return tracking_uri.rstrip("/") if is_server(tracking_uri) else UI_URL


def runs_view_url(tracking_uri: str, experiment_id: str) -> str:
    """The link to the experiment's runs table opened on RUNS_VIEW."""
    return f"{ui_base(tracking_uri)}/#/experiments/{experiment_id}/runs?viewStateShareKey={VIEW_KEY}&{TRAINING_MODE}"


def run_url(tracking_uri: str, experiment_id: str, run_id: str) -> str:
    """The link to one run's page."""
    return f"{ui_base(tracking_uri)}/#/experiments/{experiment_id}/runs/{run_id}?{TRAINING_MODE}"


def ui_hint(tracking_uri: str, experiment_id: str) -> str:
    """How to look at the runs: the command serving a local store's UI (as make ui does: one worker, MLflow's job
    runner off), and the runs view's link; once a command, after its last run (run.task, tracking.SweepRun)."""
    view = f"the runs table: {runs_view_url(tracking_uri, experiment_id)}"
    if is_server(tracking_uri):
        return f"Open {view}"
    return (f"Open the MLflow UI with: MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false mlflow ui --backend-store-uri "
            f"{tracking_uri} --workers 1\n  then {view}")
