"""Read measured leaf reflectance and transmittance spectra.

Every reader returns a :class:`Spectra` (or a list of them) whose arrays have
been fully validated, or raises :class:`SpectraError`; nothing is returned
half-parsed. The format is chosen by file suffix:

``.csvy``
    One leaf in the EcoSIS ``spectra_db`` form, e.g. the ANGERS 2003 data set
    (Féret et al. 2008) or LOPEX: a YAML header on lines starting with ``#``,
    then CSV ``wavelengths,<id>.001,<id>.002,...``, one column per replicate
    spectrum. The header's ``spectra_types`` gives each replicate column's kind
    in order (``[R, T]``, ``[R, T, R, T, ...]``, ``[R, R, R, T, T, T]``, or one
    scalar for every column); without it (absent, empty, or R's
    ``.na.character``) the columns alternate R, T, R, T, ... The replicates of
    a kind are averaged per wavelength; their spread is kept
    (:attr:`Spectra.reflectance_std`, ``_sem``, ``n_reflectance``).
``.csv``, ``.txt``, ``.dat``
    A table with a header row naming the wavelength, reflectance and
    transmittance columns in any order, in any of the spellings of
    :data:`COLUMN_ALIASES` (case-insensitive), or as named by ``columns=``;
    other columns are ignored. Without a header (first row all numbers) the
    table must have exactly three columns: wavelength, R, T. ``.csv`` is
    comma-separated; ``.txt`` and ``.dat`` are whitespace-separated and may
    start with ``#`` comment lines.
``.toml``
    HyperBlend's target format, ``wlrt = [[wavelength_nm, R, T], ...]``.

Reflectance and transmittance are directional-hemispherical fractions (0-1),
wavelengths are in nanometres. A file in percent is refused (a value above 1)
with a message saying so; read it with ``scale=0.01``.

Missing values
--------------
The ANGERS compilation leaves 124 R or T cells empty in 24 of its 226 files,
always where the signal is near zero (121 of them beyond 2400 nm, 3 in the
1932-1934 nm water band), apparently where the original value was negative.
An empty R or T cell therefore reads as NaN (in a replicated file, the
wavelength's mean is over the non-empty replicates, NaN when all are empty),
and that is the only way NaN gets into a :class:`Spectra`: the text
``nan``/``inf`` in a CSV cell and TOML ``nan``/``inf`` are refused. Use
:func:`numpy.isnan` or the ``nan*`` reductions on the arrays. An empty
wavelength cell is an error, and so is a replicate column with no value at all.

In metadata.csvy an empty cell (LOPEX leaves many) and, in ANGERS, the
sentinel -999 (every ``leaf_anth_per_area``) mark a missing value;
:func:`read_angers_metadata` turns both into ``None`` rather than NaN so that
arithmetic on a missing value fails loudly instead of propagating.

References
----------
J.-B. Féret et al. (2008). PROSPECT-4 and 5: Advances in the leaf optical
properties model separating photosynthetic pigments. Remote Sensing of
Environment 112, 3030-3043.
"""

from __future__ import annotations

import csv
import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
import yaml

__all__ = [
    "COLUMN_ALIASES",
    "MAX_FILE_BYTES",
    "MICROMETRE_LIMIT_NM",
    "micrometre_hint",
    "NEGATIVE_TOLERANCE",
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
#: Largest allowed shortfall of R or T below 0 (fraction): near zero (T at 400 nm, the
#: water bands) a spectrometer's noise and dark-current subtraction leave small negative
#: readings, which are data and are kept as read; a value below -0.005 (five times a
#: typical 0.001 noise) is not noise and is refused.
NEGATIVE_TOLERANCE = 0.005
#: Wavelengths that all lie below this (nm) look like micrometres: messages about them say so
#: (no leaf spectrometer measures below 100 nm).
MICROMETRE_LIMIT_NM = 100.0

#: Value that marks a missing number in ANGERS metadata.csvy.
ANGERS_MISSING = -999.0

_CSV_COLUMNS = ("wavelength_nm", "reflectance", "transmittance")

#: Header spellings of a plain table's columns, compared lower-cased and stripped.
COLUMN_ALIASES = MappingProxyType({
    "wavelength_nm": ("wavelength", "wavelength_nm", "wl", "lambda", "nm"),
    "reflectance": ("r", "reflectance", "refl", "rho"),
    "transmittance": ("t", "transmittance", "trans", "tau"),
})

_ANGERS_WAVELENGTH = "wavelengths"
#: spectra_types values that mean "not given": absent/empty, or R's NA as the compilation wrote it.
_SPECTRA_TYPES_UNGIVEN = (None, ".na.character", ".na")
#: What a spectra_db column kind other than R or T is (its README), for the refusal message.
_OTHER_SPECTRA_TYPES = {"PA": "pseudo-absorbance log10(1/R)", "CRR": "continuum-removed reflectance"}
_REPLICATE_COLUMN = re.compile(r"^(?P<leaf>.+)\.(?P<number>\d+)$")
_SPECTRA_TYPES_KEY = re.compile(r"^#\s*spectra_types\s*:")
_PLAIN_SUFFIXES = (".csv", ".txt", ".dat")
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
        (n,) float64 directional-hemispherical reflectance [fraction, 0-1]:
        the mean of the reflectance replicates; NaN where every cell is empty.
    transmittance : numpy.ndarray
        (n,) float64 directional-hemispherical transmittance [fraction, 0-1],
        as ``reflectance``.
    sample_id : str
        Observation id (the ``<id>`` of a csvy file's columns), or the file
        stem for the other formats.
    source : str
        Path of the file the spectra were read from.
    metadata : Mapping[str, object]
        Read-only per-leaf metadata (a metadata.csvy row from
        :func:`read_angers`); empty otherwise.
    reflectance_std, transmittance_std : numpy.ndarray or None
        (n,) sample standard deviation (``ddof=1``) of the replicates
        [fraction]; NaN where fewer than two cells are filled. None when the
        file has one replicate of that kind (every format but csvy).
    reflectance_sem, transmittance_sem : numpy.ndarray or None
        (n,) standard error of the mean [fraction]: the standard deviation
        over the square root of the number of filled cells at that
        wavelength. None as for ``*_std``.
    n_reflectance, n_transmittance : int
        Number of replicate columns of each kind (1 for single spectra).
    """

    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    sample_id: str
    source: str
    metadata: Mapping[str, object]
    reflectance_std: np.ndarray | None = None
    transmittance_std: np.ndarray | None = None
    reflectance_sem: np.ndarray | None = None
    transmittance_sem: np.ndarray | None = None
    n_reflectance: int = 1
    n_transmittance: int = 1


def read_spectra(
    path: str | os.PathLike[str],
    *,
    wavelength_range_nm: tuple[float, float] | None = None,
    columns: Mapping[str, str] | None = None,
    scale: float | None = None,
) -> Spectra:
    """Read one leaf's spectra, choosing the format by suffix.

    Parameters
    ----------
    path : str or path-like
        A ``.csvy`` (EcoSIS spectra_db, e.g. ANGERS), ``.csv``, ``.txt``,
        ``.dat`` (plain table) or ``.toml`` (HyperBlend) file.
    wavelength_range_nm : (low, high), optional
        Every wavelength must lie in ``[low, high]`` nm, e.g. the span of the
        coefficient table the spectra will be modelled with (no extrapolation).
    columns : mapping, optional
        Plain tables only: header name of a column, by role, overriding
        :data:`COLUMN_ALIASES`, e.g. ``{"wavelength_nm": "Wave",
        "reflectance": "Rleaf", "transmittance": "Tleaf"}`` (matched
        case-insensitively; roles left out are found by their aliases).
    scale : float, optional
        Factor applied to R and T before they are checked, e.g. 0.01 for a
        file in percent. Default 1 (the file holds fractions).

    Returns
    -------
    Spectra
        With empty ``metadata``.

    Raises
    ------
    SpectraError
        Unknown suffix, unreadable or oversized file, or invalid content.
    ValueError
        Unusable ``wavelength_range_nm``, ``columns`` or ``scale`` (a caller's
        error, not the file's).
    """
    readers = {".csvy": _read_angers_csvy, ".toml": _read_toml,
               **{suffix: _read_plain_table for suffix in _PLAIN_SUFFIXES}}
    suffix = Path(path).suffix.lower()
    if suffix not in readers:
        raise _error(path, f"unknown spectra format {suffix!r}; expected one of {sorted(readers)}")
    options = {"wavelength_range": _wavelength_range(wavelength_range_nm), "scale": _scale(scale)}
    if columns is not None:
        if suffix not in _PLAIN_SUFFIXES:
            raise ValueError(f"columns= applies to {', '.join(_PLAIN_SUFFIXES)} files, not {suffix} ({path})")
        options["columns"] = _column_map(columns)
    return readers[suffix](path, **options)


def read_angers_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, object]]:
    """Read a spectra_db ``metadata.csvy`` (ANGERS, LOPEX, ...): one row of leaf properties per leaf.

    Cell types follow the YAML header's ``resources.fields``: ``number`` and
    ``integer`` columns become float (``-999`` becomes ``None``), ``boolean``
    columns bool (``TRUE``/``FALSE``, any case), everything else stays str.
    An empty cell is ``None`` in a column of any type (but ``observation_id``).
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
        unconvertible cells, empty or duplicate ids, or no rows.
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
        if row["observation_id"] is None:
            raise _error(path, "empty observation_id", line)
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
    """Read the leaves of an ANGERS (or other EcoSIS spectra_db) folder with their metadata rows attached.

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
        spectra = _read_angers_csvy(available[leaf], metadata[leaf], wavelength_range=wavelength_range)
        if spectra.sample_id != leaf:
            raise _error(available[leaf], f"columns name leaf {spectra.sample_id!r}, not {leaf!r}")
        leaves.append(spectra)
    return leaves


def _read_angers_csvy(path, metadata: Mapping[str, object] | None = None, *, wavelength_range=None,
                      scale=1.0) -> Spectra:
    """Parse one spectra_db leaf file; ``sample_id`` is the id in its column names."""
    lines = _read_lines(path)
    header, start = _yaml_header(path, lines)
    header_line, names, rows = _header_row(path, _csv_rows(path, lines, start), "spectra")
    wavelength_column = _column_index(path, header_line, names, _ANGERS_WAVELENGTH)
    leaf, replicates = _replicate_columns(path, header_line, names, wavelength_column)
    kinds = _spectra_types(path, lines[:start], header, header_line, leaf, [names[k] for k in replicates])
    if not rows:
        raise _error(path, "no data rows after the column header", header_line)
    values = _table_values(path, rows, names, [wavelength_column, *replicates])
    for j, k in enumerate(replicates, start=1):
        if np.isnan(values[:, j]).all():
            raise _error(path, f"replicate column {names[k]!r} ({kinds[j - 1]}) is empty in every row", header_line)
    r, t = ([j for j, c in enumerate(kinds, start=1) if c == kind] for kind in "RT")
    column_names = ([names[replicates[j - 1]] for j in r], [names[replicates[j - 1]] for j in t])
    return _spectra(path, values[:, 0], values[:, r], values[:, t], rows, leaf, metadata or {},
                    wavelength_range, scale, column_names)


def _replicate_columns(path, line: int, names: list[str], wavelength_column: int) -> tuple[str, list[int]]:
    """(leaf id, column indices) of the ``<id>.001, <id>.002, ...`` columns, checked to be numbered in order."""
    replicates, leaves = [], []
    for k, name in enumerate(names):
        if k == wavelength_column:
            continue
        match = _REPLICATE_COLUMN.match(name)
        if match is None:
            raise _error(path, f"column {name!r} is neither {_ANGERS_WAVELENGTH!r} nor a replicate "
                         "'<id>.001', '<id>.002', ...", line)
        if int(match["number"]) != len(replicates) + 1:
            raise _error(path, f"replicate columns must be numbered .001, .002, ... in file order: "
                         f"replicate {len(replicates) + 1} is {name!r}", line)
        replicates.append(k)
        leaves.append(match["leaf"])
    if not replicates:
        raise _error(path, "no replicate columns '<id>.001', '<id>.002', ... beside "
                     f"{_ANGERS_WAVELENGTH!r}", line)
    if len(set(leaves)) > 1:
        raise _error(path, f"replicate columns name more than one leaf: {sorted(set(leaves))}", line)
    return leaves[0], replicates


def _spectra_types(path, header_lines: list[str], header: Mapping, header_line: int, leaf: str,
                   replicates: list[str]) -> list[str]:
    """The kind, "R" or "T", of each replicate column, from the YAML ``spectra_types``.

    ``header_lines`` are the file's ``#`` lines, where the key's line is looked
    up for messages; ``header_line`` is the column header's line.
    """
    key_line = next((i + 1 for i, text in enumerate(header_lines) if _SPECTRA_TYPES_KEY.match(text)), None)
    given = header.get("spectra_types")
    count = len(replicates)
    if given is None or (isinstance(given, str) and given in _SPECTRA_TYPES_UNGIVEN):
        if count % 2:
            raise _error(path, f"no spectra_types and {count} replicate columns: without spectra_types the "
                         "columns alternate R, T, so their number must be even (as many R as T)", header_line)
        return ["R", "T"] * (count // 2)
    kinds = [given] * count if isinstance(given, str) else given
    if not isinstance(kinds, list):
        raise _error(path, f"spectra_types must be R, T or a list of them, got {given!r}", key_line)
    for i, kind in enumerate(kinds, start=1):
        if kind not in ("R", "T"):
            other = _OTHER_SPECTRA_TYPES.get(kind) if isinstance(kind, str) else None
            what = f" ({other})" if other else ""
            raise _error(path, f"spectra_types entry {i} is {kind!r}{what}: only R (reflectance) and "
                         "T (transmittance) can be read", key_line)
    if len(kinds) > count:
        raise _error(path, f"missing column '{leaf}.{count + 1:03d}' (spectra_types lists {len(kinds)} spectra, "
                     f"the file has {count} replicate columns)", header_line)
    if len(kinds) < count:
        raise _error(path, f"replicate column {replicates[len(kinds)]!r} has no spectra_types entry "
                     f"(spectra_types lists {len(kinds)} spectra, the file has {count})", header_line)
    for kind, quantity in (("R", "reflectance"), ("T", "transmittance")):
        if kind not in kinds:
            raise _error(path, f"no {quantity} column: spectra_types has no {kind} entry, and both R and T "
                         "are needed", key_line)
    return kinds


def _read_plain_table(path, *, wavelength_range=None, columns=None, scale=1.0) -> Spectra:
    """Parse a plain wavelength, R, T table: comma-separated ``.csv``, whitespace-separated ``.txt``/``.dat``."""
    lines = _read_lines(path)
    if Path(path).suffix.lower() == ".csv":
        rows = _csv_rows(path, lines, 0)
    else:
        rows = [(i, text.split()) for i, text in enumerate(lines, start=1)
                if text.strip() and not text.lstrip().startswith("#")]
    if rows and all(_is_number(field) for field in rows[0][1]):
        line, first = rows[0]
        if columns:
            raise _error(path, "columns= names header columns, but the first row is numbers (no header)", line)
        if len(first) != 3:
            raise _error(path, f"no header row and {len(first)} columns: a table without a header must have "
                         "exactly 3 (wavelength_nm, reflectance, transmittance)", line)
        names, data, indices = ["column 1", "column 2", "column 3"], rows, [0, 1, 2]
    else:
        header_line, names, data = _header_row(path, rows, "spectra")
        if len(names) == 1 and ("," in names[0] or ";" in names[0]):
            raise _error(path, f"the header is one field {names[0]!r}: {Path(path).suffix} files are "
                         "whitespace-separated (save a comma-separated table as .csv)", header_line)
        indices = _plain_columns(path, header_line, names, columns or {})
        if not data:
            raise _error(path, "no data rows after the column header", header_line)
    values = _table_values(path, data, names, indices)
    return _spectra(path, values[:, 0], values[:, 1:2], values[:, 2:3], data, Path(path).stem, {},
                    wavelength_range, scale)


def _plain_columns(path, line: int, names: list[str], columns: Mapping[str, str]) -> list[int]:
    """Indices of the (wavelength, R, T) columns: named by ``columns``, else by :data:`COLUMN_ALIASES`."""
    lowered = [name.lower() for name in names]
    chosen = {}
    for role, header in columns.items():
        hits = [k for k, name in enumerate(lowered) if name == header.strip().lower()]
        if len(hits) != 1:
            problem = "missing column" if not hits else f"{len(hits)} columns named"
            raise _error(path, f"{problem} {header!r} (columns={{{role!r}: {header!r}}}; columns: "
                         f"{', '.join(names)})", line)
        if hits[0] in chosen.values():
            other = next(r for r, k in chosen.items() if k == hits[0])
            raise _error(path, f"column {names[hits[0]]!r} is given as both {other} and {role}", line)
        chosen[role] = hits[0]
    for role in _CSV_COLUMNS:
        if role in chosen:
            continue
        hits = [k for k, name in enumerate(lowered)
                if name in COLUMN_ALIASES[role] and k not in chosen.values()]
        if len(hits) != 1:
            spellings = ", ".join(COLUMN_ALIASES[role])
            problem = (f"missing column {role!r} (a header named any of {spellings}, case-insensitive, "
                       f"or columns={{{role!r}: '<header>'}})" if not hits else
                       f"{len(hits)} columns named {role!r} ({', '.join(names[k] for k in hits)}): "
                       "choose one with columns=")
            raise _error(path, f"{problem}; columns: {', '.join(names)}", line)
        chosen[role] = hits[0]
    return [chosen[role] for role in _CSV_COLUMNS]


def _read_toml(path, *, wavelength_range=None, scale=1.0) -> Spectra:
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
    return _spectra(path, values[:, 0], values[:, 1:2], values[:, 2:3], lines, Path(path).stem, {},
                    wavelength_range, scale)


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
    """Return a function converting one metadata cell of ``field_type``; an empty cell is None."""
    convert = {"number": _metadata_number, "integer": _metadata_number, "boolean": _metadata_boolean}.get(
        field_type, str)
    return lambda cell: convert(cell) if cell.strip() else None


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


def _table_values(path, rows, names: list[str], columns: Sequence[int]) -> np.ndarray:
    """(n, len(columns)) floats of ``rows`` = [(line, fields)]: column 0 the wavelength, the rest may be empty (NaN)."""
    values = np.empty((len(rows), len(columns)))
    for i, (line, fields) in enumerate(rows):
        _check_width(path, line, fields, names)
        for j, k in enumerate(columns):
            try:
                values[i, j] = _cell(fields[k], missing_ok=j > 0)
            except ValueError as exc:
                raise _error(path, f"column {names[k]!r}: {exc}", line) from None
    return values


def _cell(text: str, missing_ok: bool) -> float:
    """One spectra cell -> float; empty -> NaN where ``missing_ok``."""
    if missing_ok and not text.strip():
        return math.nan
    return _finite_float(text)


def _is_number(text: str) -> bool:
    """Whether ``text`` parses as a float (a header-less table's first row)."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def _finite_float(text: str) -> float:
    """Parse a finite float, raising ValueError naming the bad text."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"non-numeric value {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"non-finite value {text!r}")
    return value


def _spectra(path, wavelength, reflectance, transmittance, rows, sample_id: str, metadata,
             wavelength_range=None, scale=1.0, names=None) -> Spectra:
    """Validate the values read from ``rows``, average the replicates and freeze them.

    Parameters
    ----------
    wavelength : numpy.ndarray
        (n,) wavelengths [nm].
    reflectance, transmittance : numpy.ndarray
        (n, k_R) and (n, k_T) replicates [fraction, before ``scale``], NaN where empty.
    rows : sequence
        Row ``i``'s 1-based line: ``rows[i]`` or ``rows[i][0]`` (None where unknown).
    wavelength_range : (low, high) or None
        As checked by :func:`_wavelength_range`.
    scale : float
        Factor applied to R and T before the checks.
    names : (list of str, list of str), optional
        Column names of the R and T replicates, for messages (used where k > 1).
    """
    lines = [row[0] if isinstance(row, tuple) else row for row in rows]
    reflectance, transmittance = reflectance * scale, transmittance * scale
    step = np.diff(wavelength, prepend=-np.inf)
    low, high = wavelength_range or (-math.inf, math.inf)
    _refuse_first(path, lines, wavelength <= 0, lambda i: f"wavelength {wavelength[i]:g} nm is not positive")
    _refuse_first(path, lines, step == 0, lambda i: f"duplicate wavelength {wavelength[i]:g} nm")
    _refuse_first(path, lines, step < 0, lambda i: f"wavelength {wavelength[i]:g} nm follows "
                  f"{wavelength[i - 1]:g} nm: not increasing")
    _refuse_first(path, lines, (wavelength < low) | (wavelength > high), lambda i: f"wavelength {wavelength[i]:g} "
                  f"nm is outside the coefficient table's {low:g}-{high:g} nm{micrometre_hint(wavelength)}")
    replicates = (("reflectance", reflectance, names[0] if names else None),
                  ("transmittance", transmittance, names[1] if names else None))
    for bad, problem in (  # above 1 first: a file in percent gets the percent hint, not its noise
        (lambda v: v > 1, lambda q, v, i: f"{q} {v[i]:g} above 1 at {wavelength[i]:g} nm{_percent_hint(v)}"),
        (lambda v: v < -NEGATIVE_TOLERANCE, lambda q, v, i: f"negative {q} {v[i]:g} at {wavelength[i]:g} nm "
                                                          f"(below -{NEGATIVE_TOLERANCE:g}: more than noise)"),
    ):
        for quantity, values, columns in replicates:
            for j in range(values.shape[1]):
                where = f"column {columns[j]!r}: " if columns and values.shape[1] > 1 else ""
                _refuse_first(path, lines, bad(values[:, j]),
                              lambda i: where + problem(quantity, values[:, j], i))
    (r, r_std, r_sem), (t, t_std, t_sem) = _replicate_mean(reflectance), _replicate_mean(transmittance)
    _refuse_first(path, lines, r + t > 1 + R_PLUS_T_TOLERANCE, lambda i: f"R + T = {r[i] + t[i]:g} above "
                  f"1 + {R_PLUS_T_TOLERANCE:g} at {wavelength[i]:g} nm")
    wavelength, r, t, r_std, t_std, r_sem, t_sem = map(_frozen, (wavelength, r, t, r_std, t_std, r_sem, t_sem))
    return Spectra(wavelength, r, t, str(sample_id), str(path), MappingProxyType(dict(metadata)),
                   reflectance_std=r_std, transmittance_std=t_std, reflectance_sem=r_sem, transmittance_sem=t_sem,
                   n_reflectance=reflectance.shape[1], n_transmittance=transmittance.shape[1])


def _frozen(array: np.ndarray | None) -> np.ndarray | None:
    """A read-only contiguous copy of ``array`` (None stays None)."""
    if array is None:
        return None
    array = np.array(array, dtype=np.float64, order="C")
    array.flags.writeable = False
    return array


def _refuse_first(path, lines, bad: np.ndarray, problem) -> None:
    """Raise at the first row where ``bad`` holds, with the message ``problem(row index)``."""
    if bad.any():
        i = int(np.argmax(bad))
        raise _error(path, problem(i), lines[i])


def micrometre_hint(wavelength) -> str:
    """Message tail for wavelengths that all lie below :data:`MICROMETRE_LIMIT_NM` ("" otherwise)."""
    wavelength = np.asarray(wavelength, dtype=float)
    if wavelength.size and np.nanmax(wavelength) < MICROMETRE_LIMIT_NM:
        return (f"; every wavelength is below {MICROMETRE_LIMIT_NM:g} nm: if the file is in micrometres, "
                "multiply them by 1000 (the readers take nm)")
    return ""


def _percent_hint(values: np.ndarray) -> str:
    """Message tail for a value above 1 where the column's values fit percent (largest at most 100)."""
    top = float(np.nanmax(values))
    return (f"; if the file is in percent (largest value {top:g}), divide by 100 or read it with scale=0.01"
            if 1 < top <= 100 else "")


def _replicate_mean(values: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(mean, sample std, standard error) over the replicates (axis 1) of (n, k) ``values``, ignoring NaN.

    The mean is NaN where every replicate is; std and standard error are NaN
    where fewer than two are filled, and None altogether when k == 1.
    """
    if values.shape[1] == 1:
        return values[:, 0], None, None
    filled = np.isfinite(values)
    count = filled.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, np.where(filled, values, 0.0).sum(axis=1) / count, np.nan)
        squares = np.where(filled, (values - mean[:, None]) ** 2, 0.0).sum(axis=1)
        std = np.where(count > 1, np.sqrt(squares / (count - 1)), np.nan)
        sem = std / np.sqrt(count)
    return mean, std, sem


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


def _scale(scale) -> float:
    """Check a caller's ``scale`` for R and T (ValueError if unusable); None -> 1."""
    if scale is None:
        return 1.0
    try:
        value = float(scale)
    except (TypeError, ValueError):
        raise ValueError(f"scale must be a number, got {scale!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"scale must be finite and > 0, got {scale!r}")
    return value


def _column_map(columns) -> dict[str, str]:
    """Check a caller's ``columns`` mapping (role -> header name); ValueError if unusable."""
    if not isinstance(columns, Mapping):
        raise ValueError(f"columns must be a mapping of {list(_CSV_COLUMNS)} to header names, got {columns!r}")
    unknown = [role for role in columns if role not in _CSV_COLUMNS]
    if unknown:
        raise ValueError(f"columns: unknown role(s) {unknown}; expected some of {list(_CSV_COLUMNS)}")
    bad = [role for role, name in columns.items() if not isinstance(name, str) or not name.strip()]
    if bad:
        raise ValueError(f"columns: header name of {bad} must be a non-empty string")
    return dict(columns)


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
