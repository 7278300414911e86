"""Parameter CSV files -> :class:`harness.model.params.LeafParams`, refusing anything but plain decimals."""

from __future__ import annotations

import csv
import os
import re

import numpy as np

from harness.model.params import PARAM_COLUMNS, LeafParams, ParameterError

__all__ = ["MAX_PARAMS_FILE_BYTES", "read_params_csv"]

#: Parameter files larger than this (bytes) are refused unread: about 300,000
#: parameter sets written at full precision, read in about 6 s (0.4 s per MiB
#: measured on a 2-core VM) and a minute or more of rendering; split larger batches.
MAX_PARAMS_FILE_BYTES = 16 * 1024 * 1024
#: A cell must be a plain decimal number: no nan/inf, hex, underscores or text.
_DECIMAL = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


def read_params_csv(path: str | os.PathLike[str]) -> LeafParams:
    """Parameter sets from a CSV file with the header ``sigma_a,sigma_s,g[,thickness]``.

    Columns may come in any order; blank lines are skipped; a UTF-8 byte order
    mark and CRLF line ends are accepted.  Refused, with a :class:`ParameterError`
    reading ``"{path}:{line}: ..."``: a missing, unreadable, empty or oversized
    file, a missing, repeated or unknown column, a row of another width, a cell
    that is not a plain decimal number (``nan``, ``inf``, ``1_000``, ``0x10``,
    scene text such as ``1 } #system``), a number too large for a float, and a
    value outside :class:`LeafParams`' bounds.
    """
    lines = _read_text_lines(path)
    rows = []
    reader = csv.reader(lines, strict=True)
    previous = 0  # the line that ended the last row read
    try:
        for fields in reader:
            if any(field.strip() for field in fields):
                rows.append((reader.line_num, [field.strip() for field in fields]))
            previous = reader.line_num
    except csv.Error as err:  # reported at the first line of the row being read
        raise ParameterError(f"{path}:{previous + 1}: malformed CSV: {err}") from None
    if not rows:
        raise ParameterError(f"{path}: no column header (the file holds only blank lines)")
    (header_line, header), data = rows[0], rows[1:]
    _check_header(path, header_line, header)
    if not data:
        raise ParameterError(f"{path}:{header_line}: no data rows after the column header")
    columns = {name: np.empty(len(data)) for name in header}
    for i, (line, fields) in enumerate(data):
        if len(fields) != len(header):
            raise ParameterError(f"{path}:{line}: row has {len(fields)} fields, header has {len(header)}")
        for name, cell in zip(header, fields):
            columns[name][i] = _decimal(path, line, name, cell)
    try:
        return LeafParams(**columns)
    except ParameterError as err:
        line = data[err.index][0] if err.index is not None else header_line
        problem = str(err).removesuffix(f" at index {err.index}")
        raise ParameterError(f"{path}:{line}: {problem}", err.index) from None


def _read_text_lines(path) -> list[str]:
    """Lines of a UTF-8 text file no larger than MAX_PARAMS_FILE_BYTES."""
    try:
        size = os.stat(path).st_size
        if size > MAX_PARAMS_FILE_BYTES:
            raise ParameterError(f"{path}: file is {size} bytes, larger than the {MAX_PARAMS_FILE_BYTES}-byte cap")
        with open(path, "rb") as handle:
            data = handle.read(MAX_PARAMS_FILE_BYTES + 1)
    except OSError as err:
        raise ParameterError(f"{path}: cannot read file: {err.strerror or err}") from None
    if len(data) > MAX_PARAMS_FILE_BYTES:
        raise ParameterError(f"{path}: file grew past the {MAX_PARAMS_FILE_BYTES}-byte cap while being read")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise ParameterError(f"{path}:{line}: not UTF-8 text: {err.reason}") from None
    if "\0" in text:
        line = text[: text.index("\0")].count("\n") + 1
        raise ParameterError(f"{path}:{line}: NUL byte: not a text file")
    if not text.strip():
        raise ParameterError(f"{path}: file is empty")
    return [line.removesuffix("\r") for line in text.split("\n")]


def _check_header(path, line: int, header: list[str]) -> None:
    for name in header:
        if name not in PARAM_COLUMNS:
            raise ParameterError(f"{path}:{line}: unknown column {name!r}; columns are {', '.join(PARAM_COLUMNS)}")
        if header.count(name) > 1:
            raise ParameterError(f"{path}:{line}: column {name!r} appears {header.count(name)} times")
    missing = [name for name in PARAM_COLUMNS[:3] if name not in header]
    if missing:
        raise ParameterError(f"{path}:{line}: missing column(s) {', '.join(missing)}; header is {header}")


def _decimal(path, line: int, name: str, cell: str) -> float:
    if not _DECIMAL.fullmatch(cell):
        raise ParameterError(f"{path}:{line}: {name} is not a number: {cell[:80]!r}")
    value = float(cell)
    if not np.isfinite(value):
        raise ParameterError(f"{path}:{line}: {name} {cell[:80]!r} is too large for a float")
    return value
