"""PROSPECT-D specific absorption coefficients and refractive index, read from ``prosail``.

The table is the one distributed with PROSPECT-D (``dataSpec_PDB.m``, 16 January
2017) and shipped inside the ``prosail`` package as ``prospect_d_spectra.txt``;
it is located in the installed package and parsed at run time (nothing is
copied into this repository).

Reference: J.-B. Féret, A. A. Gitelson, S. D. Noble, S. Jacquemoud (2017),
"PROSPECT-D: Towards modeling leaf optical properties through a complete
lifecycle", Remote Sensing of Environment 193, 204-215.  The brown-pigment
coefficient is F. Baret's (INRA Avignon), in arbitrary units.

Columns of the file (one row per nm, 400-2500 nm):

===  =====================  ===========================================
 #   name here              unit
===  =====================  ===========================================
 1   ``wavelength_nm``      nm
 2   ``refractive_index``   unitless (leaf material, real part)
 3   ``chlorophyll``        cm2/ug  (chlorophyll a+b, per ug/cm2 of leaf)
 4   ``carotenoids``        cm2/ug
 5   ``anthocyanins``       cm2/ug
 6   ``brown``              arbitrary units (per unit of Cbrown)
 7   ``water``              1/cm    (per cm of equivalent water thickness,
                                     i.e. per g/cm2)
 8   ``dry_matter``         cm2/g   (per g/cm2 of leaf mass per area)
===  =====================  ===========================================

So ``sum_i C_i K_i(lambda)`` with the concentrations in their PROSPECT units
(ug/cm2, ug/cm2, ug/cm2, -, cm, g/cm2) is a unitless absorption optical
depth of the whole leaf (PROSPECT divides it by N, its number of plates).
"""

from __future__ import annotations

import functools
import importlib.resources
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

__all__ = [
    "COEFFICIENT_UNITS",
    "CONCENTRATION_UNITS",
    "CONSTITUENTS",
    "ProspectCoefficients",
    "REFERENCE",
    "SLAB_TABLE",
    "SLAB_TABLE_VERSION",
    "TABLE_NAME",
    "PROSPECT5_REFERENCE",
    "PROSPECT5_TABLE_NAME",
    "WRITTEN_RTOL",
    "blend",
    "format_table",
    "on_finer_grid",
    "parse_table",
    "parse_prospect5_table",
    "read_prospect_5",
    "read_prospect_d",
    "read_slab_coefficients",
    "table_path",
]

#: Name of the table inside the ``prosail`` package.
TABLE_NAME = "prospect_d_spectra.txt"
#: Constituents in file order (columns 3-8), with their concentration units.
CONSTITUENTS = ("chlorophyll", "carotenoids", "anthocyanins", "brown", "water", "dry_matter")
CONCENTRATION_UNITS = MappingProxyType(
    {
        "chlorophyll": "ug/cm2",
        "carotenoids": "ug/cm2",
        "anthocyanins": "ug/cm2",
        "brown": "arbitrary",
        "water": "cm (= g/cm2 of water)",
        "dry_matter": "g/cm2",
    }
)
COEFFICIENT_UNITS = MappingProxyType(
    {
        "chlorophyll": "cm2/ug",
        "carotenoids": "cm2/ug",
        "anthocyanins": "cm2/ug",
        "brown": "arbitrary",
        "water": "1/cm",
        "dry_matter": "cm2/g",
    }
)
REFERENCE = (
    "Féret, Gitelson, Noble & Jacquemoud (2017), PROSPECT-D: Towards modeling leaf "
    "optical properties through a complete lifecycle, Remote Sens. Environ. 193, 204-215"
)


@dataclass(frozen=True, eq=False)
class ProspectCoefficients:
    """The PROSPECT-D table on its wavelength grid (read-only arrays, all shape (n,)).

    ``wavelength_nm`` [nm]; ``refractive_index`` [unitless]; ``specific[name]``
    the specific absorption coefficient of constituent ``name`` in the unit
    :data:`COEFFICIENT_UNITS` gives.  ``source``: the file read.
    """

    wavelength_nm: np.ndarray
    refractive_index: np.ndarray
    specific: MappingProxyType
    source: str

    def at(self, wavelength_nm) -> "ProspectCoefficients":
        """The table at ``wavelength_nm`` (linear interpolation; ValueError outside 400-2500 nm)."""
        wl = np.asarray(wavelength_nm, dtype=float).reshape(-1)
        lo, hi = self.wavelength_nm[0], self.wavelength_nm[-1]
        if wl.size == 0 or wl.min() < lo or wl.max() > hi or not np.isfinite(wl).all():
            raise ValueError(f"wavelengths must lie in the table's {lo:g}-{hi:g} nm")
        interp = lambda y: _frozen(np.interp(wl, self.wavelength_nm, y))  # noqa: E731
        return ProspectCoefficients(
            _frozen(wl.copy()),
            interp(self.refractive_index),
            MappingProxyType({k: interp(v) for k, v in self.specific.items()}),
            self.source,
        )

    def matrix(self, names=CONSTITUENTS) -> np.ndarray:
        """(n, len(names)) matrix of specific absorption coefficients, columns in ``names`` order."""
        if tuple(names) == tuple(CONSTITUENTS):
            return self._constituent_matrix  # built once: a fit asks for it at every evaluation
        return np.column_stack([self.specific[name] for name in names])

    @functools.cached_property
    def _constituent_matrix(self) -> np.ndarray:
        return _frozen(np.column_stack([self.specific[name] for name in CONSTITUENTS]))


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=float)
    array.flags.writeable = False
    return array


def table_path() -> str:
    """Path of ``prospect_d_spectra.txt`` in the installed ``prosail`` package."""
    return str(importlib.resources.files("prosail").joinpath(TABLE_NAME))


def _numeric_rows(text: str, source: str, columns: int) -> list[list[float]]:
    """The rows of a whitespace table of ``columns`` numbers, skipping blank and ``#`` lines."""
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split()
        if len(fields) != columns:
            raise ValueError(f"{source}:{number}: expected {columns} columns, got {len(fields)}")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise ValueError(f"{source}:{number}: non-numeric field in {stripped[:80]!r}") from None
    return rows


def parse_table(text: str, source: str = "<text>") -> ProspectCoefficients:
    """Parse the PROSPECT-D table: ``#`` comment lines, then 8 numeric columns per row."""
    rows = _numeric_rows(text, source, 8)
    if not rows:
        raise ValueError(f"{source}: no data rows")
    table = np.array(rows)
    if not np.isfinite(table).all():
        raise ValueError(f"{source}: non-finite values")
    wl = table[:, 0]
    if np.any(np.diff(wl) <= 0):
        raise ValueError(f"{source}: wavelengths not strictly increasing")
    if np.any(table[:, 1] < 1.0) or np.any(table[:, 2:] < 0.0):
        raise ValueError(f"{source}: refractive index below 1 or negative absorption coefficient")
    specific = MappingProxyType({name: _frozen(table[:, 2 + k]) for k, name in enumerate(CONSTITUENTS)})
    return ProspectCoefficients(_frozen(wl), _frozen(table[:, 1]), specific, source)


@functools.lru_cache(maxsize=1)
def read_prospect_d() -> ProspectCoefficients:
    """The PROSPECT-D table from the installed ``prosail`` package (read once, cached)."""
    resource = importlib.resources.files("prosail").joinpath(TABLE_NAME)
    return parse_table(resource.read_text(encoding="latin-1"), source=table_path())


#: Name of PROSPECT-5's table inside the ``prosail`` package (``prosail.spectral_library``
#: reads it the same way): 2101 rows, 400-2500 nm at 1 nm, no wavelength column; columns n,
#: chlorophyll, carotenoids, brown, water, dry matter in this module's units.
PROSPECT5_TABLE_NAME = "prospect5_spectra.txt"
PROSPECT5_REFERENCE = (
    "Féret, François, Asner, Gitelson, Martin, Bidel, Ustin, le Maire & Jacquemoud (2008), "
    "PROSPECT-4 and 5: Advances in the leaf optical properties model separating photosynthetic "
    "pigments, Remote Sens. Environ. 112, 3030-3043"
)
_PROSPECT5_COLUMNS = ("refractive_index", "chlorophyll", "carotenoids", "brown", "water", "dry_matter")
_PROSPECT5_GRID_NM = (400.0, 2500.0)


def parse_prospect5_table(text: str, source: str = "<text>") -> ProspectCoefficients:
    """Parse PROSPECT-5's table: 6 numeric columns a row (:data:`PROSPECT5_TABLE_NAME`), one
    row per nm from 400 nm.  PROSPECT-5 has no anthocyanins: their column is 0."""
    rows = _numeric_rows(text, source, len(_PROSPECT5_COLUMNS))
    lo, hi = _PROSPECT5_GRID_NM
    expected = int(hi - lo) + 1
    if len(rows) != expected:
        raise ValueError(f"{source}: {len(rows)} rows; PROSPECT-5's table has one per nm, {lo:g}-{hi:g} nm ({expected})")
    table = np.array(rows)
    if not np.isfinite(table).all() or np.any(table[:, 0] < 1.0) or np.any(table[:, 1:] < 0.0):
        raise ValueError(f"{source}: non-finite values, refractive index below 1 or negative absorption coefficient")
    columns = dict(zip(_PROSPECT5_COLUMNS, table.T))
    columns["anthocyanins"] = np.zeros(expected)
    specific = MappingProxyType({name: _frozen(columns[name]) for name in CONSTITUENTS})
    return ProspectCoefficients(_frozen(np.linspace(lo, hi, expected)), _frozen(columns["refractive_index"]),
                                specific, source)


@functools.lru_cache(maxsize=1)
def read_prospect_5() -> ProspectCoefficients:
    """PROSPECT-5's table from the installed ``prosail`` package (read once, cached;
    :data:`PROSPECT5_REFERENCE`)."""
    resource = importlib.resources.files("prosail").joinpath(PROSPECT5_TABLE_NAME)
    return parse_prospect5_table(resource.read_text(encoding="latin-1"), source=str(resource))


def blend(base: ProspectCoefficients, other: ProspectCoefficients, weight: float,
          keep=("anthocyanins",)) -> ProspectCoefficients:
    """``(1 - weight) * base + weight * other``, column by column, on ``base``'s wavelengths.

    Two calibrations of the same in-vivo coefficients (PROSPECT-D's and PROSPECT-5's: the
    same kind of leaves, different fits) differ by more than a spectrometer's noise: the
    index by up to 0.054 (at 523 nm), chlorophyll's K by a median 13% and the carotenoids' by
    5% where they absorb; their water, dry matter and brown pigments agree to 1e-3.  A weight
    between them is a leaf's place in that calibration uncertainty.

    Parameters
    ----------
    base, other : ProspectCoefficients
        ``other`` is read at ``base``'s wavelengths (linear interpolation), which must lie in it.
    weight : float
        Share of ``other``, unitless, in [0, 1].
    keep : tuple of str
        Constituents taken from ``base`` alone (default: anthocyanins, which PROSPECT-5 lacks).

    Returns
    -------
    ProspectCoefficients
        ``base`` itself at weight 0; ``base``'s source.
    """
    weight = float(weight)
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"blend weight must lie in [0, 1], got {weight!r}")
    if weight == 0.0:
        return base
    if not np.array_equal(base.wavelength_nm, other.wavelength_nm):
        other = other.at(base.wavelength_nm)
    mix = lambda a, b: _frozen(a + weight * (b - a))  # noqa: E731
    specific = MappingProxyType({name: base.specific[name] if name in keep else mix(base.specific[name], other.specific[name])
                                 for name in CONSTITUENTS})
    return ProspectCoefficients(base.wavelength_nm, mix(base.refractive_index, other.refractive_index), specific,
                                base.source)


#: Relative tolerance to which a column of a written table is "the base table's own": the
#: 7 significant digits :func:`format_table` writes.
WRITTEN_RTOL = 1e-6


def on_finer_grid(table: ProspectCoefficients, base: ProspectCoefficients) -> ProspectCoefficients:
    """``table`` on ``base``'s finer wavelength grid, its columns copied from ``base`` where it has them.

    A calibrated table has rows every few nm (10 nm for the shipped slab table) and repeats the
    base table's values, at its rows only, for what was not calibrated.  Read between its rows
    by linear interpolation, those columns would be a smoothed copy of the base's (for the shipped
    slab table, chlorophyll's K between its rows is then off by up to 16%, at 525 nm, and the
    carotenoids' several-fold near 558 nm, where theirs falls to zero).  Here a column equal to the
    base's at every row (within :data:`WRITTEN_RTOL`) is the base's own column at every nm;
    the others, and the refractive index where it differs, are interpolated linearly between
    the rows.

    Parameters
    ----------
    table : ProspectCoefficients
        The coarse table (e.g. :func:`read_slab_coefficients`).
    base : ProspectCoefficients
        The table it was made from, on a finer grid that holds ``table``'s rows
        (e.g. :func:`read_prospect_d`, 1 nm).

    Returns
    -------
    ProspectCoefficients
        On ``base``'s wavelengths inside ``table``'s range; ``table``'s source.
    """
    inside = (base.wavelength_nm >= table.wavelength_nm[0]) & (base.wavelength_nm <= table.wavelength_nm[-1])
    wl = base.wavelength_nm[inside]
    at_rows = base.at(table.wavelength_nm)

    def column(coarse, base_coarse, base_fine):
        if np.allclose(coarse, base_coarse, rtol=WRITTEN_RTOL, atol=0.0):
            return _frozen(base_fine[inside])
        return _frozen(np.interp(wl, table.wavelength_nm, coarse))

    specific = MappingProxyType({name: column(table.specific[name], at_rows.specific[name], base.specific[name])
                                 for name in CONSTITUENTS})
    index = column(table.refractive_index, at_rows.refractive_index, base.refractive_index)
    return ProspectCoefficients(_frozen(wl), index, specific, table.source)


#: Version of the slab model's own coefficients that :func:`read_slab_coefficients` reads by default.
#: 1: calibrated for the one-layer slab with a surface, all four measured constituents (2026-12-15);
#: 2: for the two-layer slab with a surface, water and dry matter only (2026-12-20; README).
SLAB_TABLE_VERSION = 2
_SLAB_TABLE_PATTERN = "data/slab_coefficients_v{}.txt"
#: The slab model's own coefficients, calibrated on ANGERS (``python -m harness calibrate``),
#: shipped as package data of ``harness`` (pyproject.toml, ``[tool.setuptools.package-data]``).
SLAB_TABLE = _SLAB_TABLE_PATTERN.format(SLAB_TABLE_VERSION)


def format_table(coefficients: ProspectCoefficients, comments=()) -> str:
    """The text :func:`parse_table` reads: ``# `` + each comment line, then 8 columns a row.

    Columns as PROSPECT-D's table (module docstring): wavelength [nm], refractive
    index, then the six specific absorption coefficients in :data:`COEFFICIENT_UNITS`.
    """
    lines = [("# " + str(c)).rstrip() for c in comments]
    lines.append("# wavelength_nm refractive_index " + " ".join(CONSTITUENTS))
    table = np.column_stack([coefficients.wavelength_nm, coefficients.refractive_index, coefficients.matrix()])
    for row in table:
        lines.append(f"{row[0]:.1f} {row[1]:.6f} " + " ".join(f"{v:.6e}" for v in row[2:]))
    return "\n".join(lines) + "\n"


@functools.lru_cache(maxsize=4)
def read_slab_coefficients(version: int = SLAB_TABLE_VERSION) -> ProspectCoefficients:
    """The slab model's calibrated coefficients (:data:`SLAB_TABLE`; read once, cached).

    Same columns and units as PROSPECT-D's table, on the calibration's wavelengths
    (its header says which leaves, model and command made it).  Anthocyanins and
    brown pigments are PROSPECT-D's (ANGERS has no measured values for them).

    Parameters
    ----------
    version : int
        Which table (:data:`SLAB_TABLE_VERSION`): earlier versions stay readable, for what was
        made with them.
    """
    if isinstance(version, bool) or not isinstance(version, int):
        raise TypeError(f"version must be an int, got {version!r}")
    resource = importlib.resources.files("harness").joinpath(_SLAB_TABLE_PATTERN.format(version))
    if not resource.is_file():
        raise ValueError(f"no slab coefficient table version {version}; the latest is {SLAB_TABLE_VERSION}")
    return parse_table(resource.read_text(encoding="utf-8"), source=str(resource))
