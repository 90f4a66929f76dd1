"""`python -m dvl_deeponet.report key=value ...`: the report command (its work: compose.py)."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from ..conf import CONFIG_DIR  # pkg://dvl_deeponet.conf: the top-level conf/, packaged
from ..errors import UserError


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="report")
def main(cfg: DictConfig) -> None:
    """The report of cfg.study; a user error is one line on stderr and exit status 2."""
    # Imported here, not above: --help and --cfg only compose the config, and MLflow, pandas and the
    # figures take seconds to import.
    from mlflow import get_tracking_uri

    from ..store import faults
    from .compose import report

    try:
        with faults(cfg.tracking_uri or get_tracking_uri()):
            report(cfg)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
