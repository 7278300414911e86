"""Leaf reflectance and transmittance from biochemistry, called the way ``prosail.run_prospect`` is.

:func:`run_leaf` takes PROSPECT's concentrations under prosail's names and units
(``cab, car, cbrown, cw, cm, ant``, in ``run_prospect``'s order without ``n``),
builds the harness's slab leaf (:class:`harness.model.biochemistry.LeafBiochemistry`)
and runs the closed loop's effect chain (:func:`harness.loop.effects.simulate`)
with the effects a measured leaf needs switched on: all orders of scattering,
an integrating sphere's detector, and the leaf's two dielectric faces.  The
slab's multiple scattering comes from POV-Ray (a table of rendered slabs, built
the way ``python -m harness loop`` builds it: :func:`harness.loop.runner.loop_engine`)
or from adding-doubling.  The result is a typed :class:`LeafSpectrum`.

References
----------
S. Jacquemoud and F. Baret (1990). PROSPECT: A model of leaf optical properties
spectra. Remote Sensing of Environment 34, 75-91.

J.-B. Féret, A. A. Gitelson, S. D. Noble and S. Jacquemoud (2017). PROSPECT-D:
Towards modeling leaf optical properties through a complete lifecycle. Remote
Sensing of Environment 193, 204-215.

J. Gómez-Dans, prosail: Python bindings to the PROSPECT and SAIL models
(``prosail.run_prospect``), https://github.com/jgomezdans/prosail.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from harness.loop.effects import effect_parameters, simulate
from harness.loop.runner import ENGINES, loop_engine
from harness.model.biochemistry import BOUNDS, LeafBiochemistry
from harness.model.prospect_coefficients import read_prospect_d

__all__ = ["DEFAULT_WAVELENGTHS_NM", "PROSAIL_NAMES", "REALISTIC_EFFECTS", "LeafSpectrum", "run_leaf"]

#: prosail's parameter name -> (:class:`LeafBiochemistry` field, unit).
PROSAIL_NAMES = MappingProxyType({
    "cab": ("chlorophyll", "ug/cm2"),
    "car": ("carotenoids", "ug/cm2"),
    "cbrown": ("brown", "arbitrary units"),
    "cw": ("water", "g/cm2 (= cm of water)"),
    "cm": ("dry_matter", "g/cm2"),
    "ant": ("anthocyanins", "ug/cm2"),
})
#: What a measured leaf needs on top of the single-scattering slab: all orders of scattering,
#: the unscattered beam counted in T (an integrating sphere) and Fresnel faces (PROSPECT's alpha 40 deg).
REALISTIC_EFFECTS = ("multiple_scattering", "sphere_detection", "surface")
#: ``run_prospect``'s grid: 400-2500 nm at 1 nm.
DEFAULT_WAVELENGTHS_NM = np.arange(400.0, 2501.0, 1.0)
DEFAULT_WAVELENGTHS_NM.flags.writeable = False

# the model's own structure defaults (LeafBiochemistry's)
_DEFAULT = LeafBiochemistry()


@dataclass(frozen=True, eq=False)
class LeafSpectrum:
    """R and T of one leaf and what made them.

    Attributes
    ----------
    wavelength_nm : ndarray
        (n,) wavelengths, nm.
    reflectance, transmittance : ndarray
        (n,) directional-hemispherical reflectance and transmittance for normal
        incidence, unitless fractions of the incident flux (as ``run_prospect``'s).
    leaf : LeafBiochemistry
        The slab leaf the concentrations made (the model's field names).
    effects : tuple of str
        The switched-on effects of :data:`harness.loop.effects.EFFECTS`.
    effect_params : mapping
        ``{"effect.parameter": value}`` of those effects (defaults filled in).
    engine : str
        "povray" (rendered slab table), "adding-doubling", or "single scattering" (the closed
        form, where ``multiple_scattering`` is off).
    """

    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    leaf: LeafBiochemistry
    effects: tuple[str, ...]
    effect_params: Mapping[str, float] = field(default_factory=dict)
    engine: str = "povray"

    def as_tuple(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(wavelength_nm, reflectance, transmittance)``, the triple ``run_prospect`` returns."""
        return self.wavelength_nm, self.reflectance, self.transmittance


def run_leaf(
    cab: float = 40.0,
    car: float = 8.0,
    cbrown: float = 0.0,
    cw: float = 0.012,
    cm: float = 0.005,
    ant: float = 0.0,
    *,
    scattering: float = _DEFAULT.scattering,
    scattering_exponent: float = _DEFAULT.scattering_exponent,
    g: float = _DEFAULT.g,
    wavelength_nm=None,
    engine: str = "povray",
    effects=REALISTIC_EFFECTS,
    effect_params: Mapping[str, float] | None = None,
    cache: str | Path | None = None,
    workers: int | None = None,
) -> LeafSpectrum:
    """Leaf R and T for PROSPECT's concentrations, in ``prosail.run_prospect``'s conventions.

    ``run_prospect(n, cab, car, cbrown, cw, cm, ant=0.0)`` becomes
    ``run_leaf(cab, car, cbrown, cw, cm, ant=0.0, scattering=...)``: the same
    names, units, order and defaults of the concentrations, and 400-2500 nm at
    1 nm.  PROSPECT's structure parameter ``n`` has no counterpart: this leaf is
    one homogeneous slab, not a pile of plates, and its structure is the
    scattering optical depth ``scattering`` (at 800 nm), its power law in
    wavelength ``scattering_exponent`` and the Henyey-Greenstein asymmetry ``g``.
    Nor is the absorption divided by ``n``: the slab holds the whole leaf, so
    ``tau_a = sum_i C_i K_i`` with PROSPECT-D's specific absorption coefficients.
    As a guide, the ``scattering`` that gives PROSPECT-D's mean 800-1100 nm R for
    ``cab=40, car=8, cw=0.012, cm=0.005`` (g 0.5, the default effects; measured
    with the adding-doubling engine, the scattering rounded as shown: R within
    0.002, T within 0.011, tests/test_api.py):

    ========  ====  ====  ====  ====  ====  ====  ====
    n         1.0   1.2   1.5   1.6   2.0   2.5   3.0
    R(NIR)    0.35  0.40  0.46  0.47  0.53  0.58  0.63
    scattering 1.6  2.2   3.2   3.55  5.1   7.2   9.3
    ========  ====  ====  ====  ====  ====  ====  ====

    The two are different models of the same leaf, so that is a match of one
    band, not a conversion.

    Parameters
    ----------
    cab : float
        Chlorophyll a+b content, ug/cm2 (0-150).
    car : float
        Carotenoid content, ug/cm2 (0-40).
    cbrown : float
        Brown pigment content, arbitrary units (0-4), PROSPECT's Cbrown.
    cw : float
        Equivalent water thickness, g/cm2 = cm (0-0.08).
    cm : float
        Dry matter content (leaf mass per area), g/cm2 (0-0.04).
    ant : float
        Anthocyanin content, ug/cm2 (0-20).  Default 0, as in ``run_prospect``.
    scattering : float
        Scattering optical depth of the leaf at 800 nm, unitless (0.05-15; default 3,
        about PROSPECT's n = 1.45 by the table above).
    scattering_exponent : float
        tau_s(lambda) = scattering (lambda / 800 nm) ** -scattering_exponent (-4 to 4;
        default 0: the same scattering at every wavelength).
    g : float
        Henyey-Greenstein asymmetry of the scattering, unitless (0-0.95; default 0.5).
    wavelength_nm : array_like, optional
        Wavelengths, nm, within 400-2500 (default: 400-2500 at 1 nm).  The
        coefficients are interpolated linearly between whole nm.
    engine : {"povray", "adding-doubling"}
        The slab's multiple scattering.  "povray": POV-Ray's successive orders
        with an integrating sphere's detector, rendered on a table of 16 x 12
        slabs at this ``g`` (:class:`harness.render.slab_table.RenderedSlabTable`)
        and read by interpolation.  The table is rendered once and kept in the
        render cache: from an empty cache it costs about 158 s for the 192 slabs
        on 2 cores (per value of ``g``); from a full cache about 1 s for the
        first call of a process, then milliseconds.  "adding-doubling":
        iadpython's exact solution, tabulated (:mod:`harness.physics.slab_table`),
        about 1.5 s for the first call of a process, then milliseconds; the
        POV-Ray table's slabs differ from it by at most 0.0039 in R and 0.0018
        in T (README, closed loop).
    effects : sequence of str
        Effects of :data:`harness.loop.effects.EFFECTS` to switch on (default
        :data:`REALISTIC_EFFECTS`; ``()`` is the bare single-scattering slab that
        a POV-Ray scene without multiple scattering renders, seen by a camera).
    effect_params : mapping, optional
        ``{"effect.parameter": value}``, e.g. ``{"surface.alpha_deg": 60.0}``
        (default: :data:`harness.loop.effects.EFFECTS`' defaults; the surface's
        incidence cone is 40 deg, ``run_prospect``'s ``alpha``).
    cache : str or path, optional
        Render cache folder for ``engine="povray"`` (default
        :func:`harness.render.cache.default_cache_dir`).
    workers : int, optional
        POV-Ray processes at once while rendering the table (default: CPUs).

    Returns
    -------
    LeafSpectrum
        Wavelengths, R, T (unitless) and the leaf, effects and engine that made them.

    Raises
    ------
    ValueError
        A concentration or structure value that is not a finite number or lies
        outside its range (the message names the parameter as given here), a
        wavelength outside 400-2500 nm, an unknown engine or effect.

    Examples
    --------
    >>> from harness.api import run_leaf
    >>> leaf = run_leaf(40, 8, 0.0, 0.012, 0.005, wavelength_nm=[550, 670, 800],
    ...                 engine="adding-doubling")
    >>> [round(float(r), 3) for r in leaf.reflectance]
    [0.169, 0.059, 0.449]
    """
    given = {"cab": cab, "car": car, "cbrown": cbrown, "cw": cw, "cm": cm, "ant": ant, "scattering": scattering,
             "scattering_exponent": scattering_exponent, "g": g}
    values = {name: _checked(name, value) for name, value in given.items()}
    leaf = LeafBiochemistry(**{PROSAIL_NAMES[k][0] if k in PROSAIL_NAMES else k: v for k, v in values.items()})
    wl = _wavelengths(wavelength_nm)
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    effects = tuple(effects)
    slab_engine = None
    if "multiple_scattering" in effects:
        slab_engine = _slab_engine(engine, leaf.g, None if cache is None else str(Path(cache)), workers)
    sim = simulate(leaf, wl, effects, effect_params, engine=slab_engine)
    params = {**effect_parameters(effects), **{k: float(v) for k, v in (effect_params or {}).items()}}
    return LeafSpectrum(_frozen(sim.wavelength_nm), _frozen(sim.reflectance), _frozen(sim.transmittance), leaf,
                        sim.effects, MappingProxyType(params),
                        engine if "multiple_scattering" in effects else "single scattering")


def _checked(name: str, value) -> float:
    """``value`` as a float within its field's bounds, or a ValueError naming ``name`` (prosail's name)."""
    field_name, unit = PROSAIL_NAMES.get(name, (name, "unitless"))
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    lo, hi = BOUNDS[field_name]
    if not np.isfinite(number) or not lo <= number <= hi:
        raise ValueError(f"{name} = {value!r} is outside its range [{lo:g}, {hi:g}] {unit}")
    return number


def _wavelengths(wavelength_nm) -> np.ndarray:
    if wavelength_nm is None:
        return DEFAULT_WAVELENGTHS_NM
    try:
        wl = np.asarray(wavelength_nm, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"wavelength_nm must be numbers, got {wavelength_nm!r}") from None
    table = read_prospect_d().wavelength_nm
    lo, hi = float(table[0]), float(table[-1])
    if wl.ndim != 1 or wl.size == 0 or not np.isfinite(wl).all() or wl.min() < lo or wl.max() > hi:
        raise ValueError(f"wavelength_nm must be a non-empty 1-D sequence of wavelengths in {lo:g}-{hi:g} nm")
    return wl


@functools.lru_cache(maxsize=32)
def _slab_engine(name: str, g: float, cache_dir: str | None, workers: int | None):
    """The multiple-scattering engine, built once per process for each (engine, g, cache).

    g 0.5 is the loop's fixed-g model, so :func:`harness.loop.runner.loop_engine` builds it;
    another g gets its own rendered table.
    """
    if name == "adding-doubling":
        return loop_engine(name, "free-g")  # None: simulate's adding-doubling tables, interpolated in g
    from harness.render.cache import RenderCache

    kwargs = {"workers": workers, **({"cache": RenderCache(cache_dir)} if cache_dir else {})}
    if g == 0.5:
        return loop_engine(name, "fixed-g", **kwargs)
    from harness.render.slab_table import RenderedSlabTable

    return RenderedSlabTable.build(g, **kwargs)


def _frozen(array) -> np.ndarray:
    out = np.array(array, dtype=float)
    out.flags.writeable = False
    return out
