"""Report: the MLflow runs of a study -> the paper's tables (4, 5, 6, 8) and figures (3-6), and `beyond`.

    python -m dvl_deeponet.report study=noise_resilient      # or study=beyond, study=all, sweep=all, out_dir=...

Tables are written as Markdown, CSV (full-precision numbers) and LaTeX under OUT_DIR/<study>/, figures
beside them (the trajectory maps under OUT_DIR/figures/); everything is also logged as the artifacts
of one MLflow run `report-<study>` (tag study=report) in the experiment `<experiment_name>-reports` of the same store.
A study is one module of report/studies/ defining a Study (study.py); the paper's numbers are paper.csv,
its setup paper_setup.yaml: a table flags the rows whose runs depart from it; the sentences of the notes under the
tables are notes.yaml (sentences.py). The drift score of the runs
(dvl_deeponet/navigation.py) enters the loto and beyond tables and their Pareto figures, and `select=vrmse|drift|both`
says how the validation picks are made (nav.py).
What the runs hold is not trusted: every tag, param and name is escaped for the format it is written into
(escape.py), and every artifact read is checked first (runs.py), a malformed one one `error:` line naming the run
and the file.
"""

from .command import main

__all__ = ["main"]
