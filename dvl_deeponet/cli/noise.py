"""What dependencies print on every run that says nothing about it: dropped from the console and run.log, with no
dependency imported (Hydra's job logging builds the filter before any command runs)."""

from __future__ import annotations

import logging
import warnings

# What dependencies print on every run that says nothing about the run.
TIP_PREFIX = "💡 Tip:"  # Lightning's advertisements for its cloud loggers and model registry
LIGHTNING_LINES = (  # what Lightning logs on every run that the config already says
    "GPU available:", "TPU available:",  # once a Trainer: accelerator=cpu (conf/trainer/default.yaml)
    "`Trainer.fit` stopped: `max_epochs=",  # the bar reads N/N; logged while it is drawn, it would break its line
)
MLFLOW_LINES = (  # what MLflow logs on every run that says nothing of it
    "Validating input example against model signature",  # logging the run's model checks its own example
)
DEPENDENCY_WARNINGS = (  # what dependencies warn about on every run that a user cannot act on
    r"`isinstance\(treespec, LeafSpec\)` is deprecated",  # Lightning's pytree use on torch 2.13
    r"You are using the `dataloader_iter` step flavor",  # module.EpochSteps: an epoch per training_step
    r"Found `dataloader_iter` argument in the `training_step`",  # the same
    r"\s*'hydra/launcher/ray' is validated against ConfigStore schema",  # conf/hydra/launcher/ray.yaml by design
    r"Checkpoint directory .* exists and is not empty",  # a resume goes on in its checkpoint's folder by design
)


class DependencyNoise(logging.Filter):
    """A logging filter (conf/hydra/job_logging/dvl.yaml) that drops the dependencies' tips, LIGHTNING_LINES and
    MLFLOW_LINES."""

    def filter(self, record: logging.LogRecord) -> bool:
        """Whether to keep the record: not a tip nor one of LIGHTNING_LINES and MLFLOW_LINES."""
        return not str(record.msg).startswith((TIP_PREFIX, *LIGHTNING_LINES, *MLFLOW_LINES))


def silence_dependency_warnings() -> None:
    """Ignore the dependencies' warnings that a user cannot act on (called once per process)."""
    for message in DEPENDENCY_WARNINGS:
        warnings.filterwarnings("ignore", message=message)
