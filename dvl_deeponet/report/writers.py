"""Writing a study's tables (table.csv, table.md, table.tex) and figures into its folder."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..scoring.plots import plt  # plots selects the Agg backend
from . import escape
from .escape import latex_label, markdown_cell, markdown_text
from .specs import DISPLAY_TAG


def markdown(frame: pd.DataFrame) -> str:
    """A GitHub Markdown table (no tabulate dependency) of the text cells, each escaped (escape.markdown_cell)."""
    def row(cells) -> str:
        return "| " + " | ".join(markdown_cell(c) for c in cells) + " |"

    lines = [row(frame.columns), "|" + "---|" * len(frame.columns)]
    return "\n".join(lines + [row(cells) for cells in frame.itertuples(index=False)])


def latex(frame: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs table environment of the text cells: every cell and the caption through escape.latex, the
    environment around them the report's own."""
    body = [" & ".join(escape.latex(v) for v in row) + r" \\" for row in frame.itertuples(index=False)]
    return "\n".join([
        r"\begin{table*}[htbp]", r"\centering", rf"\caption{{{escape.latex(caption)}}}",
        rf"\label{{{latex_label(label)}}}", r"\footnotesize",
        rf"\begin{{tabular}}{{l{'c' * (len(frame.columns) - 1)}}}", r"\toprule",
        " & ".join(escape.latex(c) for c in frame.columns) + r" \\", r"\midrule", *body, r"\bottomrule",
        r"\end{tabular}", r"\end{table*}", "",
    ])


def tidy(table: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """CSV columns: who (split, estimator, tags, n), then per quantity its mean, std, value, paper; Setup, note last.

    keys: the runs' estimator keys (specs.estimator_keys); the display name is in the estimator's, no column of its own.
    """
    def part(column: str) -> tuple[str, str]:
        suffix = next((s for s in ("_mean", "_std", "_paper") if column.endswith(s)), "")
        return column.removesuffix(suffix), suffix

    table = table.drop(columns=DISPLAY_TAG, errors="ignore")
    first = [c for c in dict.fromkeys(["split", "estimator", *keys, "kind", "n"]) if c in table]
    last = [c for c in ["setup", "note"] if c in table]
    rest = [c for c in table if c not in first and c not in last]
    quantities = list(dict.fromkeys(part(c)[0] for c in rest))
    rest.sort(key=lambda c: (quantities.index(part(c)[0]), ["_mean", "_std", "", "_paper"].index(part(c)[1])))
    integers = {c: "Int64" for c in ("window", "n") if c in table}  # integers that may be empty
    return table[first + rest + last].astype(integers)


def write_table(folder: Path, study: str, title: str, numbers: pd.DataFrame, cells: pd.DataFrame,
                notes: list[str], lead: list[str] = (), more: list[tuple[str, pd.DataFrame]] = (),
                keys: list[str] = ()) -> tuple[list[Path], str]:
    """table.csv (numbers), table.md and table.tex (text cells) in folder; returns the files and the Markdown.

    lead: lines above the table (table.md); more: further (title, text cells) tables of the same numbers;
    keys: the runs' estimator keys, the CSV's first columns (tidy). Titles, cells, lead and notes are plain text,
    escaped here for each format (escape.py); a lead or note that is an escape.Markdown is written as it is.
    """
    folder.mkdir(parents=True, exist_ok=True)
    tidy(numbers, keys).to_csv(folder / "table.csv", index=False)
    tables = [f"### {markdown_cell(name)}\n\n{markdown(extra)}" for name, extra in more]
    text = "\n\n".join([f"## {markdown_cell(title)}", *map(markdown_text, lead), markdown(cells), *tables,
                         *map(markdown_text, notes)]) + "\n"
    (folder / "table.md").write_text(text, encoding="utf-8")
    (folder / "table.tex").write_text("\n".join([latex(cells, title, f"tab:report_{study}")] + [
        latex(extra, name, f"tab:report_{study}_{i}") for i, (name, extra) in enumerate(more, 2)]), encoding="utf-8")
    return [folder / f"table.{ext}" for ext in ("csv", "md", "tex")], text


def save(fig: plt.Figure, path: Path) -> Path:
    """The figure as a PNG at path (its folder made), closed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
