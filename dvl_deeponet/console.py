"""The console a user reads: no dependency tips or deprecation noise; the run's log also goes to run.log."""

from __future__ import annotations

import logging
import warnings

# What dependencies print on every run that says nothing about the run.
TIP_PREFIX = "💡 Tip:"  # Lightning's advertisements for its cloud loggers and model registry
DEPENDENCY_WARNINGS = (  # what dependencies warn about on every run that a user cannot act on
    r"`isinstance\(treespec, LeafSpec\)` is deprecated",  # Lightning's pytree use on torch 2.13
    r"You are using the `dataloader_iter` step flavor",  # module.EpochSteps: an epoch per training_step
    r"Found `dataloader_iter` argument in the `training_step`",  # the same
    r"\s*'hydra/launcher/ray' is validated against ConfigStore schema",  # conf/hydra/launcher/ray.yaml by design
)


class DependencyTips(logging.Filter):
    """A logging filter (conf/hydra/job_logging/dvl.yaml) that drops the dependencies' tips."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(TIP_PREFIX)


def silence_dependency_warnings() -> None:
    """Ignore the dependencies' warnings that a user cannot act on (called once per process)."""
    for message in DEPENDENCY_WARNINGS:
        warnings.filterwarnings("ignore", message=message)

