"""A sensor CSV file as a float64 array, or one DataError naming the file, row, column and what was expected.

The time column is also kept as written, so that times can be taken relative to a trajectory's first epoch on
the decimals themselves (`Table.relative`): a clock such as UNIX time (~1.7e9 s) then loses nothing beyond the
one rounding of the relative time to float64.
"""

from __future__ import annotations

import csv
import os
import stat
from dataclasses import dataclass
from decimal import Context, Decimal, InvalidOperation, localcontext
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DataError

# A CSV written by a decimal-comma locale (1,5 or "1,5"; ';' between columns; 1.234,5 or 1,234.5): the cell text is
# named with this hint, never parsed as another number.
LOCALE_HINT = ("(a decimal comma or a thousands separator? expected '.' as the decimal point, no thousands "
               "separators and ',' between the columns)")
# Significant digits of the decimal subtraction t - origin: a time cell with up to this many digits (a float64
# written in full has 17, a UNIX time in nanoseconds 19) is subtracted exactly, then rounded once to float64.
DECIMAL_DIGITS = 64
_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)


@dataclass(frozen=True)
class Table:
    """A parsed CSV file: its cells as float64 and its time column (the first) as written.

    Args:
        values: (rows, columns) float64, the time column on the file's own clock.
        times: the time cells' text, row by row.
    """

    values: np.ndarray  # (rows, columns) float64, the time column on the file's own clock
    times: tuple[str, ...]  # the time cells' text, row by row

    def relative(self, origin: str, origin_value: float) -> np.ndarray:
        """`values` with the time column as seconds since `origin`, float64.

        t - origin is computed on the decimals and rounded once, so the files of one recording keep their times'
        order and coincidences (a DVL epoch and an IMU sample at the same written time stay equal, a sample
        3e-14 s after an epoch stays after it) on any clock.

        Args:
            origin: the time t = 0, as written (e.g. the DVL file's first time cell).
            origin_value: `origin` as float64.

        Returns:
            A copy of `values`, its first column in s since `origin`.
        """
        values = self.values.copy()
        if len(values):
            values[:, 0] = seconds_since(self.times, origin, values[:, 0], origin_value)
        return values


def seconds_since(cells, origin: str, parsed: np.ndarray, origin_value: float) -> np.ndarray:
    """float64 of cell - origin for every time cell, in exact decimal arithmetic, rounded once.

    Args:
        cells: the time cells' text.
        origin: the time t = 0, as written.
        parsed: the cells as pandas read them, float64 (s).
        origin_value: `origin` as float64 (s).

    Returns:
        (len(cells),) float64 seconds since `origin`. A cell that pandas read as a number but Decimal cannot gives
        `parsed - origin_value` instead (the cells and the origin as float64: exact differences of the rounded
        clock).
    """
    with localcontext(Context(prec=DECIMAL_DIGITS)):
        try:
            zero = Decimal(origin)
            return np.array([float(Decimal(cell) - zero) for cell in cells], dtype=np.float64)
        except (InvalidOperation, ValueError):
            return parsed - origin_value


def read_bytes(path: Path, what: str) -> bytes:
    """The bytes of a regular file.

    The kind is taken with os.stat before the file is opened: a FIFO would block the open until a writer comes and
    a device (/dev/zero) never ends. The file is then opened without blocking and checked again on the open
    descriptor, so one swapped in between is refused too.

    Args:
        path: the file.
        what: what was expected there, for the message (e.g. "the DVL file of trajectory 4").

    Returns:
        The file's bytes.

    Raises:
        DataError: naming `path`, what it is instead (missing, a dangling symlink, a FIFO, a device, a folder...)
            or why it cannot be read, and `what` was expected.
    """
    path = Path(path)
    try:
        kind = os.stat(path).st_mode
    except FileNotFoundError:
        if os.path.islink(path):
            raise DataError(f"{path}: is a symlink to {os.readlink(path)}, which does not exist (expected {what})"
                            ) from None
        raise DataError(f"{path}: file is missing (expected {what})") from None
    except OSError as err:  # e.g. a symlink loop, a parent that is a file, a folder we may not enter
        raise DataError(f"{path}: cannot be read ({err.strerror or err}; expected {what})") from None
    if not stat.S_ISREG(kind):
        raise DataError(f"{path}: {kind_of(path, kind)}, not a regular file (expected {what})")
    try:
        fd = os.open(path, _OPEN_FLAGS)
        with os.fdopen(fd, "rb") as fh:
            kind = os.fstat(fh.fileno()).st_mode
            if not stat.S_ISREG(kind):
                raise DataError(f"{path}: {kind_of(path, kind)}, not a regular file (expected {what})")
            return fh.read()
    except OSError as err:
        raise DataError(f"{path}: cannot be read ({err.strerror or err}; expected {what})") from None


def kind_of(path: Path, mode: int) -> str:
    """What a file that is no regular file is, for a message.

    Args:
        path: the file (a symlink is named with its target).
        mode: its st_mode (os.stat's, the link followed).

    Returns:
        e.g. 'is a FIFO (named pipe)', 'is a symlink to /dev/zero, a character device'.
    """
    kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a character device" if stat.S_ISCHR(mode)
            else "a block device" if stat.S_ISBLK(mode) else "a folder" if stat.S_ISDIR(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "a special file")
    return f"is a symlink to {os.readlink(path)}, {kind}" if os.path.islink(path) else f"is {kind}"


def read_table(path: Path, expected: list[str], data: bytes | None = None) -> Table:
    """Parse one CSV file: the header `expected` and a number in every cell.

    Args:
        path: the CSV file, named by the messages.
        expected: its header's column names, in order.
        data: the file's bytes; None: read from `path`.

    Returns:
        Its Table: (rows, columns) float64 values and its time cells as written.

    Raises:
        DataError: an empty or unreadable file, another header, a cell that is not a finite number (with
            LOCALE_HINT where it looks locale-formatted), or a row with another number of fields.
    """
    rows = read_rows(path, data)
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
    return Table(values, tuple(str(cell).strip() for cell in cells[:, 0]))


def read_rows(path: Path, data: bytes | None = None) -> list[tuple[int, str, list[str]]]:
    """(line number, line text, fields) of every non-blank line of a CSV file.

    Args:
        path: the CSV file, named by the message.
        data: the file's bytes; None: read from `path`.

    Returns:
        One (line number, line text, fields) per non-blank line, a UTF-8 byte-order mark dropped.

    Raises:
        DataError: the file is not UTF-8 or not readable as CSV.
    """
    try:
        text = Path(path).read_bytes() if data is None else data
        lines = text.decode("utf-8-sig").splitlines()
        reader = csv.reader(lines, skipinitialspace=True)
        return [(reader.line_num, lines[reader.line_num - 1], fields) for fields in reader if fields]
    except (UnicodeDecodeError, csv.Error) as err:
        raise DataError(f"{path}: not a readable CSV file ({str(err).strip()})") from None


def locale_note(cell: str) -> str:
    """LOCALE_HINT for a cell that reads like a locale-formatted number (a ',' or ';' among digits).

    Args:
        cell: the cell's text.

    Returns:
        " " + LOCALE_HINT, or ''.
    """
    return f" {LOCALE_HINT}" if any(sep in cell for sep in ",;") and any(c.isdigit() for c in cell) else ""


def field_count_message(path: Path, line: int, text: str, fields: list[str], expected: list[str]) -> str:
    """The message for a row with another number of fields than the header.

    Args:
        path: the CSV file.
        line: the row's line number.
        text: the row's text.
        fields: the row's fields.
        expected: the header's column names.

    Returns:
        The column where it goes wrong (the first that is not a number, or the first with no value), and the
        row's text; LOCALE_HINT when it has more fields than columns or a ';'.
    """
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
    """Whether pandas reads the cell text as a finite number.

    Args:
        text: the cell's text.

    Returns:
        True for a finite number.
    """
    return bool(np.isfinite(pd.to_numeric(pd.Series([text], dtype=object), errors="coerce").to_numpy(float))[0])
