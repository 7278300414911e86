"""Read measured leaf reflectance and transmittance spectra.

Every reader returns a :class:`Spectra` (or a list of them) whose arrays have
been fully validated, or raises :class:`SpectraError`; nothing is returned
half-parsed. Three file formats are understood, chosen by file suffix:

``.csvy``
    One leaf of the ANGERS 2003 data set (Féret et al. 2008, Remote Sens.
    Environ. 112, 3030-3043) as compiled for EcoSIS: a YAML header on lines
    starting with ``#``, then CSV ``wavelengths,<id>.001,<id>.002`` where
    ``.001`` is reflectance and ``.002`` transmittance.
``.csv``
    Plain CSV with the header ``wavelength_nm,reflectance,transmittance`` in
    any column order; other columns are ignored.
``.toml``
    HyperBlend's target format, ``wlrt = [[wavelength_nm, R, T], ...]``.

Reflectance and transmittance are directional-hemispherical fractions (0-1),
wavelengths are in nanometres.

Missing values
--------------
The ANGERS compilation leaves 124 R or T cells empty in 24 of its 226 files,
always where the signal is near zero (121 of them beyond 2400 nm, 3 in the
1932-1934 nm water band), apparently where the original value was negative.
An empty R or T cell therefore reads as NaN, and that is the only way NaN gets
into a :class:`Spectra`: the text ``nan``/``inf`` in a CSV cell and TOML
``nan``/``inf`` are refused. Use :func:`numpy.isnan` or the ``nan*`` reductions
on the arrays. An empty wavelength cell is an error.

In ANGERS ``metadata.csvy`` the sentinel -999 marks a missing value (every
``leaf_anth_per_area``); :func:`read_angers_metadata` turns it into ``None``
rather than NaN so that arithmetic on a missing value fails loudly instead of
propagating.
"""

from __future__ import annotations

import csv
import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
import yaml

__all__ = [
    "MAX_FILE_BYTES",
    "R_PLUS_T_TOLERANCE",
    "Spectra",
    "SpectraError",
    "read_angers",
    "read_angers_metadata",
    "read_spectra",
]

#: Files larger than this (bytes) are refused before being read. An ANGERS
#: leaf file is about 38 KB and its metadata.csvy about 35 KB; a spectrum at
#: 0.1 nm steps over 350-2500 nm is about 0.7 MB. Parsing costs about 0.45 s and
#: 35 MB of memory per MB of CSV (measured, 2-core VM), so the cap bounds a read
#: at a few seconds and a few hundred MB.
MAX_FILE_BYTES = 8 * 1024 * 1024

#: Largest allowed excess of R + T over 1 (fraction). Across all 226 ANGERS
#: leaves R + T peaks at 0.9779 (an03r0232 at 942 nm), so the real data never
#: exceeds 1; 0.01 leaves room for the ~1 % calibration uncertainty of a
#: reflectance standard without admitting physically impossible spectra.
R_PLUS_T_TOLERANCE = 0.01

#: Value that marks a missing number in ANGERS metadata.csvy.
ANGERS_MISSING = -999.0

_CSV_COLUMNS = ("wavelength_nm", "reflectance", "transmittance")
_ANGERS_WAVELENGTH = "wavelengths"
_ANGERS_SPECTRA_TYPES = ["R", "T"]
_TOML_ERROR_AT = re.compile(r"\s*\(at (?:line (\d+), column \d+|end of document)\)$")
_TOML_WLRT_KEY = re.compile(r"""^[ \t]*["']?wlrt["']?[ \t]*=""", re.MULTILINE)
_TOML_TOKEN = re.compile(
    r'"""(?:\\.|[^\\])*?"""'  # multi-line basic string
    r"|'''.*?'''"  # multi-line literal string
    r'|"(?:\\.|[^"\\\n])*"'  # basic string
    r"|'[^'\n]*'"  # literal string
    r"|#[^\n]*"  # comment
    r"|[\[\]{}\n]",
    re.DOTALL,
)


class SpectraError(ValueError):
    """A spectra or metadata file that cannot be read as valid data.

    The message starts with ``"{path}:{line}: "`` (``line`` 1-based) or, where
    no single line is at fault, ``"{path}: "``.
    """


@dataclass(frozen=True, eq=False)
class Spectra:
    """Measured reflectance and transmittance of one leaf.

    Arrays are read-only. ``eq=False``: compare arrays with
    :func:`numpy.array_equal`, not ``==`` on the whole object.

    Attributes
    ----------
    wavelength_nm : numpy.ndarray
        (n,) float64 wavelengths [nm], positive and strictly increasing.
    reflectance : numpy.ndarray
        (n,) float64 directional-hemispherical reflectance [fraction, 0-1];
        NaN where the file left the cell empty.
    transmittance : numpy.ndarray
        (n,) float64 directional-hemispherical transmittance [fraction, 0-1];
        NaN where the file left the cell empty.
    sample_id : str
        ANGERS observation id, or the file stem for CSV and TOML files.
    source : str
        Path of the file the spectra were read from.
    metadata : Mapping[str, object]
        Read-only per-leaf metadata (ANGERS biochemistry from
        :func:`read_angers`); empty otherwise.
    """

    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    sample_id: str
    source: str
    metadata: Mapping[str, object]


def read_spectra(
    path: str | os.PathLike[str], *, wavelength_range_nm: tuple[float, float] | None = None
) -> Spectra:
    """Read one leaf's spectra, choosing the format by suffix.

    Parameters
    ----------
    path : str or path-like
        A ``.csvy`` (ANGERS), ``.csv`` or ``.toml`` (HyperBlend) file.
    wavelength_range_nm : (low, high), optional
        Every wavelength must lie in ``[low, high]`` nm, e.g. the span of the
        coefficient table the spectra will be modelled with (no extrapolation).

    Returns
    -------
    Spectra
        With empty ``metadata``.

    Raises
    ------
    SpectraError
        Unknown suffix, unreadable or oversized file, or invalid content.
    """
    readers = {".csvy": _read_angers_csvy, ".csv": _read_plain_csv, ".toml": _read_toml}
    suffix = Path(path).suffix.lower()
    if suffix not in readers:
        raise _error(path, f"unknown spectra format {suffix!r}; expected one of {sorted(readers)}")
    return readers[suffix](path, wavelength_range=_wavelength_range(wavelength_range_nm))


def read_angers_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, object]]:
    """Read ANGERS ``metadata.csvy``: one row of leaf properties per leaf.

    Cell types follow the YAML header's ``resources.fields``: ``number`` and
    ``integer`` columns become float (``-999`` becomes ``None``), ``boolean``
    columns bool (``TRUE``/``FALSE``, any case), everything else stays str.
    Units are those of the header (e.g. ``leaf_chltot_per_area`` in ug cm-2,
    ``leaf_water_thickness`` and ``leaf_mass_per_area`` in g cm-2).

    Parameters
    ----------
    path : str or path-like
        The metadata.csvy file.

    Returns
    -------
    dict
        ``observation_id -> {column: value}``, in file order; each row keeps
        its ``observation_id``.

    Raises
    ------
    SpectraError
        Malformed header, missing ``observation_id`` column, unequal rows,
        unconvertible cells, duplicate ids or no rows.
    """
    lines = _read_lines(path)
    header, start = _yaml_header(path, lines)
    types = _field_types(path, header)
    header_line, names, rows = _header_row(path, _csv_rows(path, lines, start), "metadata")
    _column_index(path, header_line, names, "observation_id")
    converters = [_metadata_converter(types.get(name)) for name in names]
    table: dict[str, dict[str, object]] = {}
    for line, fields in rows:
        _check_width(path, line, fields, names)
        row = {}
        for name, convert, cell in zip(names, converters, fields):
            try:
                row[name] = convert(cell)
            except ValueError as exc:
                raise _error(path, f"column {name!r}: {exc}", line) from None
        leaf = str(row["observation_id"])
        if leaf in table:
            raise _error(path, f"duplicate observation_id {leaf!r}", line)
        table[leaf] = row
    if not table:
        raise _error(path, "no metadata rows after the column header", header_line)
    return table


def read_angers(
    directory: str | os.PathLike[str],
    ids: Iterable[str] | None = None,
    *,
    wavelength_range_nm: tuple[float, float] | None = None,
) -> list[Spectra]:
    """Read ANGERS leaves with their metadata rows attached.

    Parameters
    ----------
    directory : str or path-like
        Folder holding ``metadata.csvy`` and ``spectra/<id>.csvy``.
    ids : iterable of str, optional
        Observation ids to read, in the order wanted. Default: every
        ``spectra/*.csvy`` file, sorted by id.
    wavelength_range_nm : (low, high), optional
        As for :func:`read_spectra`.

    Returns
    -------
    list of Spectra
        ``metadata`` of each is that leaf's row of metadata.csvy.

    Raises
    ------
    SpectraError
        An id without a spectra file or without a metadata row, a spectra file
        whose columns name another leaf, or any invalid file.
    """
    wavelength_range = _wavelength_range(wavelength_range_nm)
    directory = Path(directory)
    spectra_dir = directory / "spectra"
    metadata_path = directory / "metadata.csvy"
    metadata = read_angers_metadata(metadata_path)
    available = {p.stem: p for p in spectra_dir.glob("*.csvy")}
    if not available:
        raise _error(spectra_dir, "no *.csvy spectra files")
    wanted = sorted(available) if ids is None else list(ids)
    leaves = []
    for leaf in wanted:
        if leaf not in available:
            raise _error(spectra_dir, f"unknown ANGERS id {leaf!r}: no {leaf}.csvy")
        if leaf not in metadata:
            raise _error(metadata_path, f"no metadata row for {leaf!r}")
        spectra = _read_angers_csvy(available[leaf], metadata[leaf], wavelength_range)
        if spectra.sample_id != leaf:
            raise _error(available[leaf], f"columns name leaf {spectra.sample_id!r}, not {leaf!r}")
        leaves.append(spectra)
    return leaves


def _read_angers_csvy(
    path, metadata: Mapping[str, object] | None = None, wavelength_range=None
) -> Spectra:
    """Parse one ANGERS leaf file; ``sample_id`` is the id in its column names."""
    lines = _read_lines(path)
    header, start = _yaml_header(path, lines)
    spectra_types = header.get("spectra_types", _ANGERS_SPECTRA_TYPES)
    if spectra_types != _ANGERS_SPECTRA_TYPES:
        raise _error(path, f"spectra_types is {spectra_types!r}, expected {_ANGERS_SPECTRA_TYPES}")
    header_line, names, rows = _header_row(path, _csv_rows(path, lines, start), "spectra")
    r_columns = [name for name in names if name.endswith(".001")]
    if len(r_columns) != 1:
        problem = f"expected one reflectance column '<id>.001', found {r_columns}"
        raise _error(path, problem, header_line)
    leaf = r_columns[0].removesuffix(".001")
    columns = [_column_index(path, header_line, names, name)
               for name in (_ANGERS_WAVELENGTH, f"{leaf}.001", f"{leaf}.002")]
    return _table_spectra(path, rows, header_line, names, columns, leaf, metadata or {}, wavelength_range)


def _read_plain_csv(path, wavelength_range=None) -> Spectra:
    """Parse a ``wavelength_nm,reflectance,transmittance`` CSV file."""
    header_line, names, rows = _header_row(path, _csv_rows(path, _read_lines(path), 0), "spectra")
    columns = [_column_index(path, header_line, names, name) for name in _CSV_COLUMNS]
    return _table_spectra(path, rows, header_line, names, columns, Path(path).stem, {}, wavelength_range)


def _read_toml(path, wavelength_range=None) -> Spectra:
    """Parse a HyperBlend target file ``wlrt = [[wl, r, t], ...]``."""
    text = "\n".join(_read_lines(path))
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        match = _TOML_ERROR_AT.search(str(exc))
        line = (int(match[1]) if match[1] else text.count("\n") + 1) if match else None
        problem = _TOML_ERROR_AT.sub("", str(exc))
        raise _error(path, f"invalid TOML: {problem}", line) from None
    if "wlrt" not in document:
        raise _error(path, "missing key 'wlrt'")
    table = document["wlrt"]
    key_line, lines = _toml_row_lines(text, len(table) if isinstance(table, list) else 0)
    if not isinstance(table, list) or not table:
        problem = "'wlrt' must be a non-empty array of [wavelength_nm, R, T] rows"
        raise _error(path, problem, key_line)
    values = np.empty((len(table), 3))
    for i, (line, row) in enumerate(zip(lines, table)):
        if not isinstance(row, list) or len(row) != 3:
            raise _error(path, f"wlrt row {i + 1} must be [wavelength_nm, R, T], got {row!r}", line)
        for name, value in zip(_CSV_COLUMNS, row):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise _error(path, f"wlrt row {i + 1}: non-numeric {name} {value!r}", line)
            if not math.isfinite(_toml_number(value)):
                raise _error(path, f"wlrt row {i + 1}: non-finite {name} {value!r}", line)
        values[i] = [_toml_number(value) for value in row]
    return _spectra(path, lines, values, Path(path).stem, {}, wavelength_range)


def _read_lines(path) -> list[str]:
    """Return the lines of a UTF-8 text file (BOM and CR stripped), size-capped."""
    try:
        size = os.stat(path).st_size
        if size > MAX_FILE_BYTES:
            raise _error(path, f"file is {size} bytes, larger than the {MAX_FILE_BYTES}-byte cap")
        with open(path, "rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise _error(path, f"cannot read file: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise _error(path, f"file grew past the {MAX_FILE_BYTES}-byte cap while being read")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise _error(path, f"not UTF-8 text: {exc.reason}", line) from None
    if not text.strip():
        raise _error(path, "file is empty")
    return [line.removesuffix("\r") for line in text.split("\n")]


def _yaml_header(path, lines: list[str]) -> tuple[dict, int]:
    """Parse the leading ``#`` lines as YAML; return (mapping, first data line index)."""
    start = 0
    while start < len(lines) and lines[start].startswith("#"):
        start += 1
    body = [line[1:] for line in lines[:start]]
    first = 1 if body and body[0].strip() == "---" else 0
    last = len(body) - 1 if len(body) > first and body[-1].strip() == "---" else len(body)
    try:
        header = yaml.safe_load("\n".join(body[first:last]))
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + first + 1 if exc.problem_mark else None
        raise _error(path, f"malformed YAML header: {exc.problem or exc}", line) from None
    except (yaml.YAMLError, ValueError) as exc:
        raise _error(path, f"malformed YAML header: {exc}") from None
    if header is None:
        return {}, start
    if not isinstance(header, dict):
        raise _error(path, f"YAML header is a {type(header).__name__}, not a mapping", 1)
    return header, start


def _field_types(path, header: Mapping) -> dict[str, str]:
    """Map column name -> declared type from a csvy ``resources.fields`` list."""
    resources = header.get("resources") or {}
    fields = resources.get("fields", []) if isinstance(resources, dict) else None
    if not isinstance(fields, list) or not all(isinstance(f, dict) and "name" in f for f in fields):
        raise _error(path, "YAML header 'resources.fields' must be a list of {name, type}")
    return {str(field["name"]): str(field.get("type", "string")) for field in fields}


def _metadata_converter(field_type: str | None):
    """Return a function converting one metadata cell of ``field_type``."""
    if field_type in ("number", "integer"):
        return _metadata_number
    if field_type == "boolean":
        return _metadata_boolean
    return str


def _metadata_number(cell: str) -> float | None:
    """Cell -> float, or None for the ANGERS missing-value sentinel."""
    value = _finite_float(cell)
    return None if value == ANGERS_MISSING else value


def _metadata_boolean(cell: str) -> bool:
    """``TRUE``/``FALSE`` (any case) -> bool."""
    word = cell.strip().lower()
    if word not in ("true", "false"):
        raise ValueError(f"expected TRUE or FALSE, got {cell!r}")
    return word == "true"


def _csv_rows(path, lines: list[str], start: int) -> list[tuple[int, list[str]]]:
    """Parse ``lines[start:]`` as CSV; return (1-based line, fields) of non-blank rows.

    A row must sit on one line: a quote left open would otherwise swallow the
    lines after it and the error would surface far from its cause.
    """
    reader = csv.reader(lines[start:], strict=True)
    rows = []
    previous = 0
    try:
        for fields in reader:
            if reader.line_num - previous > 1:
                problem = f"malformed CSV: quoted field opened on line {start + previous + 1} is not closed on it"
                raise _error(path, problem, start + previous + 1)
            previous = reader.line_num
            if fields and (len(fields) > 1 or fields[0].strip()):
                rows.append((start + reader.line_num, fields))
    except csv.Error as exc:  # reported at the first line of the row being parsed
        raise _error(path, f"malformed CSV: {exc}", start + previous + 1) from None
    return rows


def _header_row(path, rows: list, what: str) -> tuple[int, list[str], list]:
    """Split off the column header row: (its line, stripped names, data rows)."""
    if not rows:
        raise _error(path, f"no column header and no {what} rows")
    (line, names), *data = rows
    return line, [name.strip() for name in names], data


def _column_index(path, line: int, names: list[str], name: str) -> int:
    """Index of the single column called ``name``."""
    count = names.count(name)
    if count != 1:
        problem = "missing column" if count == 0 else f"{count} columns named"
        raise _error(path, f"{problem} {name!r} (columns: {', '.join(names)})", line)
    return names.index(name)


def _check_width(path, line: int, fields: list[str], names: list[str]) -> None:
    """Refuse a row whose field count differs from the header's."""
    if len(fields) != len(names):
        raise _error(path, f"row has {len(fields)} fields, header has {len(names)}", line)


def _table_spectra(path, rows, header_line, names, columns, sample_id, metadata, wavelength_range) -> Spectra:
    """Convert CSV rows to a Spectra using ``columns`` = (wl, R, T) indices."""
    if not rows:
        raise _error(path, "no data rows after the column header", header_line)
    lines = np.empty(len(rows), dtype=np.int64)
    values = np.empty((len(rows), 3))
    for i, (line, fields) in enumerate(rows):
        _check_width(path, line, fields, names)
        lines[i] = line
        for j, k in enumerate(columns):
            try:
                values[i, j] = _cell(fields[k], missing_ok=j > 0)
            except ValueError as exc:
                raise _error(path, f"column {names[k]!r}: {exc}", line) from None
    return _spectra(path, lines, values, sample_id, metadata, wavelength_range)


def _cell(text: str, missing_ok: bool) -> float:
    """One spectra cell -> float; empty -> NaN where ``missing_ok``."""
    if missing_ok and not text.strip():
        return math.nan
    return _finite_float(text)


def _finite_float(text: str) -> float:
    """Parse a finite float, raising ValueError naming the bad text."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"non-numeric value {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"non-finite value {text!r}")
    return value


def _spectra(path, lines, values: np.ndarray, sample_id: str, metadata, wavelength_range=None) -> Spectra:
    """Validate (n, 3) ``values`` = (wl [nm], R, T) read from ``lines`` and freeze them.

    ``lines[i]`` is the 1-based line of row ``i`` (None where unknown);
    ``wavelength_range`` is None or a checked (low, high) from :func:`_wavelength_range`.
    """
    wavelength, reflectance, transmittance = (np.ascontiguousarray(c) for c in values.T)
    step = np.diff(wavelength, prepend=-np.inf)
    low, high = wavelength_range or (-math.inf, math.inf)
    checks = [
        (wavelength <= 0, "wavelength {w:g} nm is not positive"),
        (step == 0, "duplicate wavelength {w:g} nm"),
        (step < 0, "wavelength {w:g} nm follows {prev:g} nm: not increasing"),
        ((wavelength < low) | (wavelength > high),
         f"wavelength {{w:g}} nm is outside the coefficient table's {low:g}-{high:g} nm"),
        (reflectance < 0, "negative reflectance {r:g} at {w:g} nm"),
        (transmittance < 0, "negative transmittance {t:g} at {w:g} nm"),
        (reflectance > 1, "reflectance {r:g} above 1 at {w:g} nm"),
        (transmittance > 1, "transmittance {t:g} above 1 at {w:g} nm"),
        (reflectance + transmittance > 1 + R_PLUS_T_TOLERANCE,
         f"R + T = {{s:g}} above 1 + {R_PLUS_T_TOLERANCE:g} at {{w:g}} nm"),
    ]
    for bad, problem in checks:
        if bad.any():
            i = int(np.argmax(bad))
            w, r, t = values[i]
            prev = wavelength[i - 1] if i else math.nan
            raise _error(path, problem.format(w=w, r=r, t=t, s=r + t, prev=prev), lines[i])
    for array in (wavelength, reflectance, transmittance):
        array.flags.writeable = False
    return Spectra(wavelength, reflectance, transmittance, str(sample_id), str(path),
                   MappingProxyType(dict(metadata)))


def _wavelength_range(wavelength_range_nm) -> tuple[float, float] | None:
    """Check a (low, high) wavelength span [nm] given by the caller (ValueError if unusable)."""
    if wavelength_range_nm is None:
        return None
    try:
        low, high = (float(v) for v in wavelength_range_nm)
    except (TypeError, ValueError):
        raise ValueError(f"wavelength_range_nm must be (low, high) in nm, got {wavelength_range_nm!r}") from None
    if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
        raise ValueError(f"wavelength_range_nm must be finite with 0 < low <= high, got {wavelength_range_nm!r}")
    return low, high


def _toml_number(value: int | float) -> float:
    """TOML int or float -> float; ints beyond float range become inf."""
    try:
        return float(value)
    except OverflowError:
        return math.inf


def _toml_row_lines(text: str, n_rows: int) -> tuple[int | None, list[int | None]]:
    """1-based lines of the ``wlrt =`` key and of each of its ``n_rows`` rows.

    Scans brackets from the key, skipping strings and comments. Where the key
    is not found, lines are None; where the scan does not find exactly
    ``n_rows`` rows (e.g. scalar elements), every row gets the key's line.
    """
    match = _TOML_WLRT_KEY.search(text)
    if match is None:
        return None, [None] * n_rows
    key_line = text.count("\n", 0, match.start()) + 1
    line, depth, rows = key_line, 0, []
    for token in _TOML_TOKEN.finditer(text, match.end()):
        kind = token[0]
        if kind in ("[", "{"):
            depth += 1
            if depth == 2:
                rows.append(line)
        elif kind in ("]", "}"):
            depth -= 1
            if depth == 0:
                break
        line += kind.count("\n")
    return key_line, rows if len(rows) == n_rows else [key_line] * n_rows


def _error(path, problem: str, line: int | None = None) -> SpectraError:
    """Build a SpectraError reading ``path:line: problem`` (or ``path: problem``)."""
    where = f"{os.fspath(path)}:{line}" if line is not None else os.fspath(path)
    return SpectraError(f"{where}: {problem}")
