"""Tabulated component data read from CSV (the engine's fuel map, the flywheel's spin-loss
curve): one reader, so that every table file gets the same checks and each error is one
line naming the design field, the file and, for a bad value, the line or data row.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

__all__ = ["read_numeric_csv"]


def _rows(file: Path, label: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """(header, [(line number, fields)]) of a CSV file; ``#`` lines and blank lines skipped."""
    try:
        text = file.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{label} is not UTF-8 text ({exc.reason} at byte {exc.start})") \
            from None
    numbered = [(number, line) for number, line in enumerate(text.splitlines(), start=1)
                if line.strip() and not line.lstrip().startswith("#")]
    if not numbered:
        raise ValueError(f"{label} is empty (no header line)")
    try:
        parsed = list(csv.reader([line for _, line in numbered], skipinitialspace=True))
    except csv.Error as exc:
        raise ValueError(f"{label} is not a readable CSV ({exc})") from None
    header = [c.strip() for c in parsed[0]]
    rows = [(number, fields) for (number, _), fields in zip(numbered[1:], parsed[1:])]
    for number, fields in rows:
        if len(fields) != len(header):
            raise ValueError(f"{label} is not a readable CSV (line {number} has {len(fields)} "
                             f"fields, the header {len(header)})")
    return header, rows


def read_numeric_csv(path: str, field: str, what: str, columns, one_of=(), optional=()):
    """The CSV file ``path`` (named by the design field ``field``, e.g.
    ``flywheel.spin_loss_csv``; a ``what`` such as "spin-loss curve" in messages) as a
    DataFrame whose ``columns`` (required), the first present of ``one_of`` (one of them
    required) and ``optional`` columns hold finite floats (other columns stay text).

    UTF-8 with or without a byte-order mark; ``#`` lines are comments. ValueError (one
    line) for a missing or unreadable file, a missing column, a row with another number of
    fields than the header (its line named), and a blank, non-numeric, NaN or infinite
    cell (its data row named).
    """
    import pandas as pd

    if not str(path).strip():
        raise ValueError(f"{field} = {path!r}: the path is empty")
    file = Path(path)
    if file.is_dir():
        raise ValueError(f"{field} = {path!r} is a directory, not a CSV file")
    if not file.is_file():
        raise ValueError(f"{field} = {path!r}: file does not exist")
    label = f"{what} {str(path)!r}"
    header, rows = _rows(file, label)
    if len(set(header)) != len(header):
        raise ValueError(f"{label}: a column name repeats ({header})")
    if not rows:
        raise ValueError(f"{label} has no data rows")
    for column in columns:
        if column not in header:
            raise ValueError(f"{label}: missing column {column!r}; found {header}")
    chosen = next((c for c in one_of if c in header), None)
    if one_of and chosen is None:
        raise ValueError(f"{label}: needs a {' or a '.join(repr(c) for c in one_of)} column; "
                         f"found {header}")
    frame = pd.DataFrame({name: [fields[i].strip() for _, fields in rows]
                          for i, name in enumerate(header)})
    for column in [*columns, *([chosen] if chosen else []), *(c for c in optional if c in header)]:
        raw = frame[column]
        values = pd.to_numeric(raw, errors="coerce").to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            cell = raw.iloc[bad[0]]
            shown = "a blank cell" if cell == "" else repr(cell)
            raise ValueError(f"{label}: {column} is not a finite number on data row "
                             f"{bad[0] + 1} ({shown})")
        frame[column] = values
    return frame
