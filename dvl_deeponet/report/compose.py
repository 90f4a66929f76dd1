"""The report composed: every registered study with runs -> its tables and figures, logged as one MLflow run."""

from __future__ import annotations

import time
from pathlib import Path

import mlflow
import pandas as pd
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT
from omegaconf import DictConfig

from ..errors import UserError
from ..tracking.store import check_existing_store, configure_mlflow, git_commit, prepare_store, process_tags, start_run
from ..tracking.ui import NOTE_TAG, reports_tags
from .departures import departures, warning
from .departures import note as setup_note
from .escape import Markdown, console, markdown_cell, markdown_text
from .maps import trajectory_maps
from .nav import select_rule
from .runs import broken_off, find_runs
from .specs import estimator_keys
from .study import Study, registry
from .writers import save, write_table


def report_study(study: Study, runs: pd.DataFrame, cfg: DictConfig) -> tuple[list[Path], str]:
    """Table and figures of one study into OUT_DIR/<study>/; returns the files and the table's Markdown."""
    folder = Path(cfg.out_dir) / study.name
    sweeps = ", ".join(sorted(set(runs["tags.sweep_id"]) - {""})) or "(single runs)"
    source = f"{len(runs)} FINISHED MLflow runs (tag study={study.name}), sweep: {sweeps}."
    tables = study.build(runs, cfg)
    figures = [save(fig, folder / name) for name, fig in tables.figures.items() if fig is not None]
    setups = tables.numbers.get("setup", pd.Series(dtype=object))
    flags = departures(setups)
    if flags:  # also on the console: a table beside the paper's numbers must not hide it
        print(console(f"warning: {study.name}: runs not in the paper's setup: {'; '.join(flags)} "
                      f"(the Setup column of {folder / 'table.md'})"))
    unfinished = broken_off(study.name, set(runs["tags.sweep_id"]), cfg)
    if unfinished:  # a table of a sweep broken off holds only some of its runs: it must say so
        print(console(f"warning: {study.name}: {unfinished}; the table holds its {len(runs)} FINISHED runs only"))
        source += f" Not finished: {unfinished}."
    notes = [*tables.notes, *([setup_note()] if setups.notna().any() else []), source]
    notes += [figure_link(f.stem, f.name) for f in figures]
    files, text = write_table(folder, study.name, study.title, tables.numbers, tables.cells, notes,
                              [warning(flags)] if flags else [], tables.more, estimator_keys(runs))
    return files + figures, text


def figure_link(name: str, path: str) -> Markdown:
    """The Markdown image of a figure (the README moves its path into the study's folder)."""
    return Markdown(f"![{markdown_cell(name)}]({path})")


def log_report(study: str, files: list[Path], sweeps: dict[str, str], cfg: DictConfig, started: float) -> str:
    """One MLflow run `report-<study>` holding every file written, so the report shows in the UI; it starts when
    the command did (`started`, time.time())."""
    # Its own experiment: reports hold tables, not metrics, and would clutter the training runs' table.
    experiment_id = prepare_store(cfg.tracking_uri, f"{cfg.experiment_name}-reports", reports_tags())
    tags = {"study": "report", "reported_study": study, "sweep": str(cfg.sweep), MLFLOW_GIT_COMMIT: git_commit(),
            **process_tags(),
            # MLflow's UI renders the note as Markdown
            NOTE_TAG: markdown_text(f"Tables and figures of {study} from the runs of experiment {cfg.experiment_name}")}
    with start_run(experiment_id, started, f"report-{study}", tags) as run:
        mlflow.log_params({f"sweep_id/{s}": v for s, v in sweeps.items()})
        for path in files:
            parent = path.parent.relative_to(cfg.out_dir).as_posix()
            mlflow.log_artifact(str(path), None if parent == "." else parent)
        return run.info.run_id


def report(cfg: DictConfig, started: float | None = None) -> list[Path]:
    """Every table and figure of cfg.study (or of every registered study with runs), logged as one MLflow run;
    `started` (time.time()): when the command began, the run's start (default: now)."""
    started = time.time() if started is None else started
    configure_mlflow()
    chosen = _chosen_studies(cfg)
    select_rule(cfg)  # a bad select=... before any store is read or file written
    cfg.tracking_uri = cfg.tracking_uri or mlflow.get_tracking_uri()
    check_existing_store(cfg.tracking_uri)
    mlflow.set_tracking_uri(cfg.tracking_uri)
    files, texts, sweeps = _report_studies(chosen, cfg)
    if not texts:
        raise UserError(f"no FINISHED runs of any study in experiment {cfg.experiment_name!r} of {cfg.tracking_uri}"
                        " (a study is a multirun; single runs are in no study's tables): make one with `python -m "
                        f"dvl_deeponet.run -m experiment={chosen[0].name}`, or every study with `make reproduce`, "
                        "then report again")
    files += trajectory_maps(cfg, Path(cfg.out_dir) / "figures")
    if cfg.study == "all":
        files.append(_summary(texts, files, cfg))
    run_id = log_report(cfg.study, files, sweeps, cfg, started)
    print(f"\nReport of {cfg.study}: {len(files)} files under {Path(cfg.out_dir).resolve()}")
    for path in files:
        print(f"  {path}")
    print(f"MLflow run {run_id} (report-{cfg.study}, experiment {cfg.experiment_name}-reports) in {cfg.tracking_uri}")
    return files


def _chosen_studies(cfg: DictConfig) -> list[Study]:
    """The studies cfg.study names: one, or every registered one (all); a UserError for a name not registered."""
    studies = registry()
    if cfg.study != "all" and cfg.study not in studies:
        raise UserError(f"unknown study {cfg.study!r}; choose one of {', '.join(studies)} or all")
    return list(studies.values()) if cfg.study == "all" else [studies[cfg.study]]


def _report_studies(chosen: list[Study], cfg: DictConfig) -> tuple[list[Path], list[str], dict[str, str]]:
    """Each chosen study with runs into OUT_DIR/<study>/: the files written, each table's Markdown with its figure
    links from OUT_DIR (for the summary README), and each study's sweeps; a study without runs is left out under
    study=all and a UserError (with what did not finish) otherwise."""
    files, texts, sweeps, missing = [], [], {}, []
    for study in chosen:
        runs = find_runs(study.name, cfg)
        if runs.empty:
            if cfg.study != "all":
                raise _no_runs(study, cfg)
            missing.append(study.name)
            continue
        sweeps[study.name] = ",".join(sorted(set(runs["tags.sweep_id"]))) or "-"
        study_files, text = report_study(study, runs, cfg)
        files += study_files
        # The summary README sits one folder above the table: its figure links need the study's folder.
        texts.append("\n".join(f"![{line[2:].replace('](', f']({study.name}/', 1)}" if line.startswith("![")
                               else line for line in text.splitlines()))
    if missing and texts:  # none at all is the report's error
        print(console(f"note: no runs of {', '.join(missing)} in {cfg.tracking_uri}: left out of the report (each is "
                      "made by `python -m dvl_deeponet.run -m experiment=<study>`)"))
    return files, texts, sweeps


def _no_runs(study: Study, cfg: DictConfig) -> UserError:
    """The error of a study asked for by name that has no FINISHED runs, with what of it did not finish."""
    unfinished = broken_off(study.name, None, cfg)  # e.g. a sweep KILLED before any job ended
    return UserError(f"no FINISHED runs with tag study={study.name} (sweep={cfg.sweep}) in experiment "
                     f"{cfg.experiment_name!r} of {cfg.tracking_uri}" + (f" ({unfinished})" if unfinished else "")
                     + f"; run `python -m dvl_deeponet.run -m experiment={study.name}` first, or pass tracking_uri=...")


def _summary(texts: list[str], files: list[Path], cfg: DictConfig) -> Path:
    """OUT_DIR/README.md of study=all: every table, then the trajectory maps among `files`; returns its path."""
    path = Path(cfg.out_dir) / "README.md"
    maps = [figure_link(f.stem, f.relative_to(cfg.out_dir).as_posix()) for f in files if f.parent.name == "figures"]
    path.write_text("\n\n".join(["# DVL-DeepONet report: every study", *texts, *maps]) + "\n", encoding="utf-8")
    return path
