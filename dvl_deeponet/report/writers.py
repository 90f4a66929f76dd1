"""Writing a study's tables (table.csv, table.md, table.tex) and figures into its folder."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ..plots import plt  # plots selects the Agg backend
from .specs import DISPLAY_TAG


def markdown(frame: pd.DataFrame) -> str:
    """A GitHub Markdown table (no tabulate dependency)."""
    lines = ["| " + " | ".join(frame.columns) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def latex(frame: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs table environment of the text cells."""
    def tex(cell) -> str:
        text = str(cell)
        for old, new in [("%", r"\%"), ("_", r"\_"), ("&", r"\&"), ("#", r"\#"),
                         ("±", r"$\pm$"), ("R²", r"$R^2$")]:
            text = text.replace(old, new)
        return text

    body = [" & ".join(tex(v) for v in row) + r" \\" for row in frame.itertuples(index=False)]
    return "\n".join([
        r"\begin{table*}[htbp]", r"\centering", rf"\caption{{{tex(caption)}}}", rf"\label{{{label}}}",
        r"\footnotesize", rf"\begin{{tabular}}{{l{'c' * (len(frame.columns) - 1)}}}", r"\toprule",
        " & ".join(tex(c) for c in frame.columns) + r" \\", r"\midrule", *body, r"\bottomrule",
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
    keys: the runs' estimator keys, the CSV's first columns (tidy).
    """
    folder.mkdir(parents=True, exist_ok=True)
    tidy(numbers, keys).to_csv(folder / "table.csv", index=False)
    tables = [f"### {name}\n\n{markdown(extra)}" for name, extra in more]
    text = "\n\n".join([f"## {title}", *lead, markdown(cells), *tables, *notes]) + "\n"
    (folder / "table.md").write_text(text)
    (folder / "table.tex").write_text("\n".join([latex(cells, title, f"tab:report_{study}")] + [
        latex(extra, name, f"tab:report_{study}_{i}") for i, (name, extra) in enumerate(more, 2)]))
    return [folder / f"table.{ext}" for ext in ("csv", "md", "tex")], text


def save(fig: plt.Figure, path: Path) -> Path:
    """The figure as a PNG at path (its folder made), closed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
