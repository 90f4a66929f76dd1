"""`python -m dvl_deeponet.report key=value ...`: the report command (its work: compose.py)."""

from __future__ import annotations

import time

import hydra
from omegaconf import DictConfig

from ..cli.edge import one_line_errors, run_entry
from ..cli.help import answered_help
from ..conf import CONFIG_DIR  # pkg://dvl_deeponet.conf: the top-level conf/, packaged


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="report")
def task(cfg: DictConfig) -> None:
    """The report of cfg.study; a store fault is a StoreError (one line, run_entry)."""
    started = time.time()  # the report's MLflow run starts here: its duration is the command's
    # Imported here, not above: --help and --cfg only compose the config, and MLflow, pandas and the
    # figures take seconds to import.
    from mlflow import get_tracking_uri

    from ..tracking.store import faults
    from .compose import report

    with one_line_errors(), faults(cfg.tracking_uri or get_tracking_uri(), option="tracking_uri"):
        report(cfg, started)


def main() -> None:
    """`python -m dvl_deeponet.report [OVERRIDES]`: a user error, a store fault or Hydra's own error (a bad
    override) is one `error:` line and exit status 2 (cli.edge.run_entry)."""
    if not answered_help("report"):  # --help alone: from the config package, without Hydra's composition
        run_entry(task)
