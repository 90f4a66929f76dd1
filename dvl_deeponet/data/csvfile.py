"""A sensor CSV file as a float64 array, or one DataError naming the file, row, column and what was expected."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError

LOCALE_HINT = ("(a decimal comma or a thousands separator? expected '.' as the decimal point, no thousands "
               "separators and ',' between the columns)")


def read_table(path: Path, expected: list[str]) -> np.ndarray:
    """Parse one CSV file: the header `expected` and a number in every cell; (rows, columns) float64."""
    rows = read_rows(path)
    if not rows:
        raise DataError(f"{path}: file is empty (expected the header {','.join(expected)})")
    (_, text, header), body = rows[0], rows[1:]
    if [c.strip() for c in header] != expected:
        if ";" in text or "\t" in text:
            raise DataError(f"{path}: row 1 (the header), column 1: got {text!r}, expected the columns "
                            f"{','.join(expected)} {LOCALE_HINT}")
        raise DataError(f"{path}: columns are {[c.strip() for c in header]}, expected {expected}")
    short = next((i for i, (_, _, fields) in enumerate(body) if len(fields) != len(expected)), len(body))
    cells = np.array([fields for _, _, fields in body[:short]], dtype=object).reshape(short, len(expected))
    values = np.column_stack([pd.to_numeric(cells[:, j], errors="coerce") for j in range(len(expected))])
    values = values.astype(np.float64).reshape(short, len(expected))
    bad = ~np.isfinite(values)
    if bad.any():  # reported here with the cell's text (validate would only see NaN)
        i, col = np.argwhere(bad)[0]
        raise DataError(f"{path}: row {body[i][0]}, column '{expected[col]}': expected a finite number, got "
                        f"{cells[i, col]!r}{locale_note(cells[i, col])}")
    if short < len(body):
        line, text, fields = body[short]
        raise DataError(field_count_message(path, line, text, fields, expected))
    return values


def read_rows(path: Path) -> list[tuple[int, str, list[str]]]:
    """(line number, line text, fields) of every non-blank line of a CSV file."""
    try:
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
        reader = csv.reader(lines, skipinitialspace=True)
        return [(reader.line_num, lines[reader.line_num - 1], fields) for fields in reader if fields]
    except (UnicodeDecodeError, csv.Error) as err:
        raise DataError(f"{path}: not a readable CSV file ({str(err).strip()})") from None


def locale_note(cell: str) -> str:
    """LOCALE_HINT for a cell that reads like a locale-formatted number (a ',' or ';' among digits)."""
    return f" {LOCALE_HINT}" if any(sep in cell for sep in ",;") and any(c.isdigit() for c in cell) else ""


def field_count_message(path: Path, line: int, text: str, fields: list[str], expected: list[str]) -> str:
    """A row with another number of fields than the header: the column where it goes wrong, and the row's text."""
    n, k = len(expected), len(fields)
    bad = next((j for j, f in enumerate(fields[:n]) if not is_number(f)), k if k < n else None)
    # More fields than columns: a ',' inside the numbers (a decimal comma, a thousands separator) split them.
    hint = f" {LOCALE_HINT}" if k > n or ";" in text else ""
    row = f"the row {text!r} has {k} fields, the header {n}"
    if bad is None:
        return f"{path}: row {line}: {row}{hint}"
    got = repr(fields[bad]) if bad < k else "no value"
    return f"{path}: row {line}, column '{expected[bad]}': expected a finite number, got {got} ({row}){hint}"


def is_number(text: str) -> bool:
    """Whether pandas reads the cell text as a finite number."""
    return bool(np.isfinite(pd.to_numeric(pd.Series([text], dtype=object), errors="coerce").to_numpy(float))[0])
