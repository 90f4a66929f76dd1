"""Entry point: `python -m dvl_deeponet.run variant=III split=S2` trains, selects, tests and logs one run."""

from __future__ import annotations

import logging
import os
import time

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from .cli.edge import as_process, one_line_errors, run_entry
from .cli.help import answered_help
from .conf import CONFIG_DIR  # pkg://dvl_deeponet.conf: the top-level conf/, packaged
from .config import runspec

log = logging.getLogger(__name__)
_command_started: float | None = None  # set by main(): a run's MLflow duration counts the command's startup too


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def task(cfg: DictConfig) -> float | None:
    """The Hydra task: train, select, test and log one run (with `members`, one per seed).

    SIGTERM and SIGINT end it with signals.Stopped: exit status 143 or 130, the MLflow run KILLED.

    Args:
        cfg: the run's composed config.

    Returns:
        What a sweeper minimizes: the kept checkpoint's validation VRMSE (m/s), never a test score; with members,
        the mean over the seeds trained (each selected on validation, as a seed alone would be); None when the job
        made no run (a study's scenario the estimator cannot serve, a model-based estimator's seed other than 0).
    """
    # The job's start: its MLflow runs start here, so that their durations are the job's. A single run's job is the
    # whole command, whose startup (Hydra's callbacks import MLflow and Lightning) main() timed; a multirun's
    # jobs start here, after the sweep's.
    single = HydraConfig.get().mode == RunMode.RUN
    started = _command_started if single and _command_started else time.time()
    # A first line at once: what runs and where it writes, before the seconds of imports and data (a config
    # without its run name, logger.mlflow, is refused below: check_config).
    hydra_cfg = HydraConfig.get()
    if OmegaConf.select(cfg, "logger.mlflow.run_name"):
        log.info("%s %s (%.1f s): output in %s", "run" if single else f"job {hydra_cfg.job.num}:",
                 "-".join(runspec.name_parts(cfg, list(hydra_cfg.overrides.task))), time.time() - started,
                 hydra_cfg.runtime.output_dir)
    # Imported here, not above: --help, --cfg and --info only compose the config, and the training side
    # (torch, Lightning, MLflow) takes seconds to import. The job's logging is Hydra's (conf/hydra/job_logging):
    # MLflow, imported after it was set up, would add a handler of its own and say its lines twice, on stderr.
    os.environ.setdefault("MLFLOW_CONFIGURE_LOGGING", "false")
    import mlflow

    from .cli.signals import stop_signals
    from .tracking.store import tracking_uri
    from .tracking.ui import ui_hint
    from .training.job import train_and_test

    with one_line_errors(single):
        with stop_signals():
            runs = train_and_test(cfg, started)
        if runs and single:  # a multirun's: once, after its jobs (SweepRun)
            experiment = mlflow.get_experiment_by_name(cfg.logger.mlflow.experiment_name)
            log.info(ui_hint(tracking_uri(cfg), experiment.experiment_id))
    # members: the mean over the seeds trained (each selected on validation, as a seed alone would be)
    return sum(r["val/vrmse_best"] for r in runs) / len(runs) if runs else None


def main() -> None:
    """`python -m dvl_deeponet.run [OVERRIDES]`: the task, every user error one `error:` line and exit status 2.

    Hydra's own errors (a bad override, an unknown option) and the output folder's refusals end so too.
    """
    global _command_started
    _command_started = time.time()
    if not answered_help("config"):  # --help alone: from the config package, without Hydra's composition
        run_entry(task)


def cli() -> None:
    """The command `dvl-run` and `python -m dvl_deeponet.run`: main, as a process of its own (cli.edge.as_process)."""
    as_process(main)


if __name__ == "__main__":
    cli()
