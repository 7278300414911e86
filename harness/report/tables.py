"""Tables of the reports: markdown text and CSV files, one writer each.

Every report of ``results/`` builds its tables as ``(header, rows)``: a list of
column names and a list of rows of plain values (numbers, strings).  Floats are
written to CSV with 9 significant digits (enough to read back a float32 render
exactly, and short); markdown cells take a number of significant digits or a
format per column, and show a missing value (NaN, None) as "-".
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

__all__ = ["format_cell", "markdown_lines", "markdown_table", "write_csv", "write_tables"]

#: CSV text of a float: 9 significant digits.
CSV_FLOAT = "{:.9g}"


def format_cell(value, digits: int = 4, fmt: str | None = None, missing: str = "-") -> str:
    """Markdown text of one cell.

    Parameters
    ----------
    value : object
        A number or anything with a ``str``.  Strings are written as they are.
    digits : int
        Significant digits of a float when ``fmt`` is None.
    fmt : str, optional
        ``str.format`` pattern for a number (int or float), e.g. ``"{:.4f}"`` or ``"{:.0f}x"``.
    missing : str
        Text of a non-finite float or None.

    Returns
    -------
    str
    """
    if value is None:
        return missing
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            return missing
        return fmt.format(float(value)) if fmt else f"{float(value):.{digits}g}"
    if fmt and isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return fmt.format(int(value))
    return str(value)


def markdown_lines(header: Sequence[str], rows: Sequence[Sequence], digits: int = 4,
                   formats: Sequence[str | None] | None = None, missing: str = "-") -> list[str]:
    """A markdown table as lines: header, ``|---|`` rule, one line per row (see :func:`format_cell`).

    ``formats``: one ``str.format`` pattern (or None) per column.
    """
    formats = list(formats) if formats is not None else [None] * len(header)
    if len(formats) != len(header):
        raise ValueError(f"{len(formats)} formats for {len(header)} columns")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [format_cell(v, digits, f, missing) for v, f in zip(row, formats)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def markdown_table(header: Sequence[str], rows: Sequence[Sequence], digits: int = 4,
                   formats: Sequence[str | None] | None = None, missing: str = "-") -> str:
    """:func:`markdown_lines` as text ending in a newline."""
    return "\n".join(markdown_lines(header, rows, digits, formats, missing)) + "\n"


def write_csv(path, header: Sequence[str], rows) -> None:
    """One CSV file: the header, then the rows; floats as :data:`CSV_FLOAT`, the rest as ``str``."""
    with Path(path).open("w", newline="") as stream:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(header)
        writer.writerows([[CSV_FLOAT.format(v) if isinstance(v, (float, np.floating)) else v for v in row]
                          for row in rows])


def write_tables(folder, tables: Mapping[str, tuple[Sequence[str], Sequence[Sequence]]]) -> list[str]:
    """Every ``{file name: (header, rows)}`` as a CSV file in ``folder``; the names written."""
    for name, (header, rows) in tables.items():
        write_csv(Path(folder) / name, header, rows)
    return list(tables)
