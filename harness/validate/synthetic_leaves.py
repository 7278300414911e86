"""Synthetic leaves from engines that are not the closed loop's fit model.

The closed loop (:mod:`harness.loop.closed_loop`) checked on leaves made by its own
forward model cannot reveal an assumption the generator shares with the fit.
The leaves here come from other engines, then pass through an instrument with
known effects, so that a generalisation suite knows what the loop should find:

Engines (all on PROSPECT's 1 nm grid, 400-2500 nm; R and T are what an
integrating sphere sees for a normal collimated beam, unitless)
------------------------------------------------------------------------------
``"iadpython"``
    One homogeneous slab solved exactly by adding-doubling (S. A. Prahl's
    ``iadpython``) with **dielectric boundaries**: refractive index ``n``
    (constant in wavelength) inside, 1 outside, no glass slides, so Fresnel
    reflection at each face and total internal reflection inside are treated
    angle by angle.  Absorption optical depth ``tau_a(lambda) = sum_i C_i
    K_i(lambda)`` (PROSPECT-D's coefficients,
    :func:`harness.model.biochemistry.absorption_depth`), scattering optical depth
    ``scattering`` (constant in wavelength), Henyey-Greenstein ``g``.  R is
    iadpython's UR1 (specular reflection of the top face included), T its UT1
    (the unscattered beam included): for ``omega = 0`` they equal the Fresnel
    plate ``r + (1-r)^2 r e^{-2 tau} / (1 - r^2 e^{-2 tau})`` and
    ``(1-r)^2 e^{-tau} / (1 - r^2 e^{-2 tau})``, ``r = ((n-1)/(n+1))^2``, within
    1.5e-8 in R and 4.3e-7 in T (the doubling's own direct beam) at 32 points
    for n 1.35-1.55 and tau 0-10 (tests/test_synthetic_leaves.py).  Unlike the loop's
    ``surface`` effect (PROSPECT's n(lambda), the transmissivity averaged over a
    cone of half-width alpha, light inside taken as diffuse) nothing here is
    averaged over angle.
``"prospect-d"``, ``"prospect-5"``
    ``prosail.run_prospect`` (PROSPECT-D: Féret et al. 2017; PROSPECT-5: Féret
    et al. 2008, whose coefficients and refractive index differ from the
    PROSPECT-D table the loop fits with, and which has no anthocyanins): a pile
    of ``N`` plates (Jacquemoud & Baret 1990), incidence averaged over a cone of
    half-width 40 deg.  PROSPECT-PRO (Féret et al. 2021) is not in prosail
    2.0.5, which knows versions "5" and "D" only.

How the iadpython spectrum is computed: for one leaf ``tau_s``, ``g`` and ``n``
are fixed, so R and T depend on wavelength only through ``tau_a``.  They are
solved exactly at :data:`TABLE_NODES` values of ``tau_a`` spread evenly in
``ln tau_a`` over the leaf's range and read at each wavelength by cubic splines
(of R and of ln T).  Against the exact solution at every 7th wavelength of the
most and least absorbing leaves of the ranges below, 64 nodes are within 6e-8 in
R and 2e-7 in T (32 nodes: 1.4e-6, 3.8e-6).  Quadrature: :data:`QUAD_PTS` = 32
is within 1.2e-5 in R and 1.4e-5 in T of 48 points over 40 random slabs of these
ranges (g <= 0.9; 16 points: 2.5e-4, 2.1e-4).  iadpython's Radau rule is exact
to 1e-11 for up to 16 points and 9e-9 at 24 but off by 5e-5 at 32
(:mod:`harness.physics.adding_doubling`); with ``n > 1`` it splits the points
into a Gauss rule below the critical angle and a Radau rule above, half each,
so at most 48 points (24 Radau) are accepted, and 24 when ``n = 1``.

Instrument (:class:`Instrument`, applied in this order, after the engine)
-------------------------------------------------------------------------
* ``bandpass`` (``fwhm_nm`` > 0) and ``offset`` (``offset_nm`` != 0): the value
  reported at wavelength lambda_k is the engine's 1 nm spectrum averaged with
  a Gaussian of FWHM ``fwhm_nm`` centred at ``lambda_k + offset_nm``
  (:func:`gaussian_bandpass`).  Both are in the loop's library (its
  ``bandpass`` effect has ``fwhm_nm`` and ``offset_nm``).  Where the kernel
  runs past 400 or 2500 nm it is cut there and renormalised (the loop repeats
  the end value instead); without a bandpass the spectrum is interpolated
  linearly and held at its end values.
* resampling to ``step_nm`` over ``start_nm``-``stop_nm``.
* out of the loop's library: ``gain`` (R multiplied by ``reflectance_gain``, a
  sphere's reference-white error) and ``stray_light`` (constant
  ``stray_reflectance`` added to R, ``stray_transmittance`` to T).
* noise (not an effect): white Gaussian of ``noise_sigma`` on R and on T,
  optionally plus a spectrally correlated Gaussian component of
  ``correlated_sigma`` (white noise smoothed by a Gaussian of standard deviation
  ``correlation_nm``, rescaled to that sigma), from a seeded numpy Generator.

References
----------
S. A. Prahl, M. J. C. van Gemert, A. J. Welch (1993), "Determining the optical
properties of turbid media by using the adding-doubling method", Appl. Opt. 32,
559-568.
J.-B. Féret, C. François, G. P. Asner, et al. (2008), "PROSPECT-4 and 5: Advances
in the leaf optical properties model separating photosynthetic pigments",
Remote Sens. Environ. 112, 3030-3043.
J.-B. Féret, A. A. Gitelson, S. D. Noble, S. Jacquemoud (2017), "PROSPECT-D:
Towards modeling leaf optical properties through a complete lifecycle", Remote
Sens. Environ. 193, 204-215.
J.-B. Féret, K. Berger, F. de Boissieu, Z. Malenovský (2021), "PROSPECT-PRO for
estimating content of nitrogen-containing leaf proteins and other carbon-based
constituents", Remote Sens. Environ. 252, 112173.
S. Jacquemoud, F. Baret (1990), "PROSPECT: A model of leaf optical properties
spectra", Remote Sens. Environ. 34, 75-91.
G. G. Stokes (1862), "On the intensity of the light reflected from or transmitted
through a pile of plates", Proc. R. Soc. Lond. 11, 545-556.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Mapping

import iadpython
import numpy as np
import prosail
from scipy.interpolate import CubicSpline

from harness.model.biochemistry import LeafBiochemistry, absorption_depth
from harness.model.prospect_coefficients import CONSTITUENTS, read_prospect_d
from harness.physics.adding_doubling import single_threaded_blas

__all__ = [
    "ENGINES",
    "ENGINE_GRID_NM",
    "IN_LIBRARY_EFFECTS",
    "OUT_OF_LIBRARY_EFFECTS",
    "IN_LIBRARY_KINDS",
    "OUT_OF_LIBRARY_KINDS",
    "LEAF_RANGES",
    "QUAD_PTS",
    "REDUCED_SCATTERING",
    "TABLE_NODES",
    "Instrument",
    "SyntheticCase",
    "draw_leaf",
    "iadpython_slab",
    "iadpython_leaf",
    "prospect_leaf",
    "engine_spectrum",
    "gaussian_bandpass",
    "instrument_signal",
    "observe",
    "make_case",
    "suite",
]

#: Engines, in the order :func:`suite` deals them out.
ENGINES = ("iadpython", "prospect-d", "prospect-5")
#: The engines' wavelength grid, nm (PROSPECT's: 400-2500 at 1 nm).
ENGINE_GRID_NM = np.arange(400.0, 2501.0)
ENGINE_GRID_NM.flags.writeable = False
#: Effects the closed loop's library can represent (its ``bandpass`` effect).
IN_LIBRARY_EFFECTS = frozenset({"bandpass", "offset"})
#: Effects it has no component for.
OUT_OF_LIBRARY_EFFECTS = frozenset({"stray_light", "gain"})
#: Quadrature points of the iadpython engine (convergence in the module docstring).
QUAD_PTS = 32
#: Exact solutions per iadpython leaf, interpolated in ln tau_a (module docstring).
TABLE_NODES = 64

#: (low, high) of the uniform draws of :func:`draw_leaf`, in the units of
#: :class:`harness.model.biochemistry.LeafBiochemistry` where it has the field.
LEAF_RANGES = MappingProxyType({
    "chlorophyll": (10.0, 80.0),            # ug/cm2
    "carotenoid_ratio": (0.12, 0.30),       # carotenoids / chlorophyll (clipped to 2-18 ug/cm2)
    "carotenoids": (2.0, 18.0),             # ug/cm2
    "anthocyanins": (0.0, 3.0),             # ug/cm2 (0 for PROSPECT-5)
    "brown": (0.05, 0.6),                   # arbitrary; 0 on 3 leaves in 4
    "water": (0.005, 0.03),                 # cm
    "dry_matter": (0.002, 0.012),           # g/cm2
    "scattering": (2.0, 8.0),               # iadpython: tau_s, unitless
    "g": (0.4, 0.9),                        # iadpython: Henyey-Greenstein asymmetry
    "n": (1.35, 1.55),                      # iadpython: refractive index of the slab
    "N": (1.2, 2.5),                        # PROSPECT: number of plates
})
#: iadpython: accepted range of the reduced scattering (1 - g) tau_s, unitless.  At
#: tau_a = 0.03 and n = 1.45 it spans R 0.36-0.59, T 0.53-0.29, the near-infrared
#: plateau of PROSPECT's leaves here (R 0.40-0.59, T 0.35-0.50); with tau_s <= 8
#: it leaves g <= 0.85.
REDUCED_SCATTERING = (1.2, 4.8)
#: Share of leaves drawn with brown pigments.
BROWN_SHARE = 0.25
#: PROSPECT's solid angle of incidence, deg (prosail's default).
PROSPECT_ALPHA_DEG = 40.0

_PROSAIL_VERSION = {"prospect-d": "D", "prospect-5": "5"}
#: Most quadrature points whose iadpython Radau rule is accurate (module docstring).
_MAX_QUAD_PTS = {"matched": 24, "dielectric": 48}
#: Gaussian kernels are cut at this many standard deviations.
_TRUNCATE_SIGMAS = 5.0
_FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))


def _frozen(array) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.flags.writeable = False
    return array


# --------------------------------------------------------------------------- engines


def iadpython_slab(tau_a, tau_s: float, g: float, n: float, quad_pts: int = QUAD_PTS):
    """Exact R and T of a slab with dielectric faces, for a normal collimated beam.

    Parameters
    ----------
    tau_a : array_like
        Absorption optical depths, unitless, >= 0.
    tau_s : float
        Scattering optical depth, unitless, >= 0.
    g : float
        Henyey-Greenstein asymmetry, 0 <= g < 1 (iadpython's delta-M is for
        forward peaks).
    n : float
        Refractive index of the slab (>= 1); 1 outside, no slides.
    quad_pts : int
        Quadrature points, even, 4 to 48 (24 when ``n == 1``).

    Returns
    -------
    reflectance, transmittance : ndarray
        iadpython's UR1 and UT1, unitless: all light leaving the lit face
        (specular reflection included) and the far face (the unscattered beam
        included), as an integrating sphere sees them.
    """
    tau_a = np.atleast_1d(np.asarray(tau_a, dtype=float))
    limit = _MAX_QUAD_PTS["matched" if n == 1.0 else "dielectric"]
    if isinstance(quad_pts, bool) or quad_pts != int(quad_pts) or quad_pts % 2 or not 4 <= quad_pts <= limit:
        raise ValueError(f"quad_pts must be an even integer in [4, {limit}] for n = {n}, got {quad_pts!r}")
    if not (np.isfinite(tau_a).all() and (tau_a >= 0).all()):
        raise ValueError("tau_a must be finite and >= 0")
    if not (tau_s >= 0 and 0.0 <= g < 1.0 and n >= 1.0):
        raise ValueError(f"need tau_s >= 0, 0 <= g < 1, n >= 1; got {tau_s}, {g}, {n}")
    sample = iadpython.Sample(a=0.5, b=1.0, g=float(g), d=1.0, n=float(n),
                              n_above=1.0, n_below=1.0, quad_pts=int(quad_pts))
    out = np.empty((tau_a.size, 2))
    with single_threaded_blas():  # small matrices: BLAS threads only contend
        for i, absorption in enumerate(tau_a):
            sample.b = tau_s + absorption
            sample.a = tau_s / sample.b if sample.b > 0 else 0.0
            out[i] = sample.rt()[:2]
    return out[:, 0], out[:, 1]


def _concentrations(truth: Mapping[str, float]) -> LeafBiochemistry:
    return LeafBiochemistry(**{name: truth.get(name, 0.0) for name in CONSTITUENTS})


def iadpython_leaf(truth: Mapping[str, float], quad_pts: int = QUAD_PTS,
                   table_nodes: int | None = TABLE_NODES):
    """R and T of an iadpython leaf on :data:`ENGINE_GRID_NM`.

    Parameters
    ----------
    truth : mapping
        The six concentrations of :data:`harness.model.prospect_coefficients.CONSTITUENTS`
        (their units; absent ones are 0), ``scattering`` (tau_s, unitless), ``g``
        and ``n``.
    quad_pts : int
        Quadrature points (:func:`iadpython_slab`).
    table_nodes : int or None
        Exact solutions interpolated in ln tau_a (module docstring); None solves
        every wavelength exactly (2101 solutions, some 30 times slower).

    Returns
    -------
    wavelength_nm, reflectance, transmittance : ndarray
        nm; unitless (:func:`iadpython_slab`).
    """
    coefficients = read_prospect_d()
    tau_a = absorption_depth(_concentrations(truth), coefficients)
    slab = dict(tau_s=float(truth["scattering"]), g=float(truth["g"]), n=float(truth["n"]), quad_pts=quad_pts)
    low, high = max(float(tau_a.min()), 1e-9), max(float(tau_a.max()), 1e-9)
    if table_nodes is None or high <= low * (1.0 + 1e-9):
        reflectance, transmittance = iadpython_slab(tau_a, **slab)
    else:
        nodes = np.linspace(math.log(low), math.log(high), int(table_nodes))
        r_nodes, t_nodes = iadpython_slab(np.exp(nodes), **slab)
        x = np.log(np.maximum(tau_a, low))
        reflectance = CubicSpline(nodes, r_nodes)(x)
        transmittance = np.exp(CubicSpline(nodes, np.log(t_nodes))(x))  # T falls like exp(-tau)
    return coefficients.wavelength_nm, reflectance, transmittance


def prospect_leaf(truth: Mapping[str, float], version: str = "D"):
    """R and T of a PROSPECT leaf from ``prosail.run_prospect``.

    Parameters
    ----------
    truth : mapping
        ``N`` (plates) and the concentrations in PROSPECT's units (chlorophyll,
        carotenoids, anthocyanins ug/cm2, brown arbitrary, water cm, dry_matter
        g/cm2); absent ones are 0.  ``alpha_deg`` (default 40).
    version : {"D", "5"}
        prosail's ``prospect_version``; "5" ignores anthocyanins.

    Returns
    -------
    wavelength_nm, reflectance, transmittance : ndarray
        400-2500 nm at 1 nm; unitless hemispherical R and T.
    """
    c = _concentrations(truth)
    wl, r, t = prosail.run_prospect(
        float(truth["N"]), c.chlorophyll, c.carotenoids, c.brown, c.water, c.dry_matter,
        ant=c.anthocyanins, prospect_version=version,
        alpha=float(truth.get("alpha_deg", PROSPECT_ALPHA_DEG)))
    return np.asarray(wl, dtype=float), np.asarray(r, dtype=float), np.asarray(t, dtype=float)


@functools.lru_cache(maxsize=256)
def _cached_spectrum(engine: str, items: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    truth = dict(items)
    if engine == "iadpython":
        spectrum = iadpython_leaf(truth)
    elif engine in _PROSAIL_VERSION:
        spectrum = prospect_leaf(truth, _PROSAIL_VERSION[engine])
    else:
        raise ValueError(f"unknown engine {engine!r}; known: {ENGINES}")
    return tuple(_frozen(a) for a in spectrum)


def engine_spectrum(engine: str, truth: Mapping[str, float]):
    """(wavelength_nm, reflectance, transmittance) of ``engine`` for ``truth``, 1 nm grid.

    Read-only arrays, cached per (engine, truth): the twins of :func:`suite` share one.
    """
    return _cached_spectrum(engine, tuple(sorted((k, float(v)) for k, v in truth.items())))


def draw_leaf(engine: str, rng: np.random.Generator) -> dict[str, float]:
    """Biochemistry and engine parameters of one leaf, uniform in :data:`LEAF_RANGES`.

    Carotenoids are drawn as a ratio to chlorophyll (leaves hold them together),
    clipped to 2-18 ug/cm2; brown pigments on a :data:`BROWN_SHARE` of leaves;
    iadpython's ``scattering`` and ``g`` are redrawn until the reduced scattering
    lies in :data:`REDUCED_SCATTERING`.
    Returns the ``truth`` of a :class:`SyntheticCase` (units there).
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; known: {ENGINES}")
    u = lambda name: float(rng.uniform(*LEAF_RANGES[name]))  # noqa: E731
    chlorophyll = u("chlorophyll")
    truth = {
        "chlorophyll": chlorophyll,
        "carotenoids": float(np.clip(chlorophyll * u("carotenoid_ratio"), *LEAF_RANGES["carotenoids"])),
        "anthocyanins": 0.0 if engine == "prospect-5" else u("anthocyanins"),
        "brown": u("brown") if rng.uniform() < BROWN_SHARE else 0.0,
        "water": u("water"),
        "dry_matter": u("dry_matter"),
    }
    if engine == "iadpython":
        while True:  # a realistic near-infrared plateau needs enough reduced scattering
            scattering, g = u("scattering"), u("g")
            if REDUCED_SCATTERING[0] <= (1.0 - g) * scattering <= REDUCED_SCATTERING[1]:
                break
        truth.update(scattering=scattering, scattering_exponent=0.0, g=g, n=u("n"))
    else:
        truth.update(N=u("N"), alpha_deg=PROSPECT_ALPHA_DEG)
    return truth


# --------------------------------------------------------------------------- instrument


@dataclass(frozen=True)
class Instrument:
    """What the spectrometer does to the leaf's spectrum (module docstring).

    Parameters
    ----------
    fwhm_nm : float
        FWHM of the Gaussian bandpass, nm; 0 for none (point samples).
    offset_nm : float
        Wavelength offset: lambda_k reports the spectrum at lambda_k + offset, nm.
    step_nm, start_nm, stop_nm : float
        Reported wavelengths ``start, start + step, ...`` up to ``stop``, nm
        (within 400-2500).
    reflectance_gain : float
        R is multiplied by it (1: no ``gain``), unitless.
    stray_reflectance, stray_transmittance : float
        Constants added to R and T (0: no ``stray_light``), unitless.
    noise_sigma : float
        1-sigma of the white Gaussian noise on R and on T, unitless.
    correlated_sigma, correlation_nm : float
        1-sigma of a correlated Gaussian component (unitless) and its
        correlation length (standard deviation of the smoothing Gaussian, nm).
    """

    fwhm_nm: float = 0.0
    offset_nm: float = 0.0
    step_nm: float = 5.0
    start_nm: float = 400.0
    stop_nm: float = 2450.0
    reflectance_gain: float = 1.0
    stray_reflectance: float = 0.0
    stray_transmittance: float = 0.0
    noise_sigma: float = 0.001
    correlated_sigma: float = 0.0
    correlation_nm: float = 25.0

    def __post_init__(self):
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        bad = sorted(k for k, v in values.items()
                     if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v))
        if bad:
            raise ValueError(f"{', '.join(bad)} must be finite numbers")
        for name, value in values.items():
            object.__setattr__(self, name, float(value))
        if min(self.fwhm_nm, self.noise_sigma, self.correlated_sigma) < 0 or self.reflectance_gain <= 0:
            raise ValueError("fwhm_nm, noise_sigma, correlated_sigma must be >= 0 and reflectance_gain > 0")
        if self.step_nm <= 0 or self.correlation_nm <= 0:
            raise ValueError("step_nm and correlation_nm must be > 0")
        if not ENGINE_GRID_NM[0] <= self.start_nm <= self.stop_nm <= ENGINE_GRID_NM[-1]:
            raise ValueError(f"need 400 <= start_nm <= stop_nm <= 2500, got {self.start_nm}, {self.stop_nm}")

    @property
    def wavelength_nm(self) -> np.ndarray:
        """The reported wavelengths, nm."""
        count = int(math.floor((self.stop_nm - self.start_nm) / self.step_nm + 1e-9)) + 1
        return self.start_nm + self.step_nm * np.arange(count)

    @property
    def effects(self) -> tuple[str, ...]:
        """Names of the effects switched on (noise is not one)."""
        present = (("bandpass", self.fwhm_nm > 0), ("offset", self.offset_nm != 0),
                   ("gain", self.reflectance_gain != 1),
                   ("stray_light", self.stray_reflectance != 0 or self.stray_transmittance != 0))
        return tuple(name for name, on in present if on)

    @property
    def in_library(self) -> bool:
        """Whether the loop's library holds every effect switched on."""
        return set(self.effects) <= IN_LIBRARY_EFFECTS

    @property
    def total_sigma(self) -> float:
        """1-sigma of all the noise added, unitless."""
        return math.hypot(self.noise_sigma, self.correlated_sigma)

    def replace(self, **changes) -> "Instrument":
        return dataclasses.replace(self, **changes)


def gaussian_bandpass(grid_nm, spectrum, centres_nm, fwhm_nm: float) -> np.ndarray:
    """``spectrum`` averaged with a Gaussian slit function centred at each of ``centres_nm``.

    Parameters
    ----------
    grid_nm : array_like
        Uniform, increasing wavelengths of ``spectrum``, nm.
    spectrum : array_like
        Values on ``grid_nm`` (any unit).
    centres_nm : array_like
        Centres of the slit function, nm.
    fwhm_nm : float
        Its full width at half maximum, nm; 0 interpolates linearly.

    Returns
    -------
    ndarray
        One value per centre: sum_j w_j s_j / sum_j w_j over the grid points
        within 5 standard deviations, w_j the Gaussian at grid_j - centre.  The
        kernel is cut at the grid's ends and renormalised (so a constant stays
        that constant); centres outside the grid take the end values when
        ``fwhm_nm`` is 0.
    """
    grid = np.asarray(grid_nm, dtype=float)
    values = np.asarray(spectrum, dtype=float)
    centres = np.asarray(centres_nm, dtype=float)
    if fwhm_nm == 0:
        return np.interp(centres, grid, values)
    step = float(grid[1] - grid[0])
    sigma = fwhm_nm / _FWHM_PER_SIGMA
    half = int(math.ceil(_TRUNCATE_SIGMAS * sigma / step))
    index = np.floor((centres - grid[0]) / step).astype(int)[:, None] + np.arange(-half, half + 2)
    inside = (index >= 0) & (index < grid.size)
    index = np.clip(index, 0, grid.size - 1)
    distance = grid[index] - centres[:, None]
    weight = np.where(inside & (np.abs(distance) <= _TRUNCATE_SIGMAS * sigma),
                      np.exp(-0.5 * (distance / sigma) ** 2), 0.0)
    if not (weight.sum(axis=1) > 0).all():
        raise ValueError("a bandpass centre lies more than 5 standard deviations outside the grid")
    return (weight * values[index]).sum(axis=1) / weight.sum(axis=1)


def _correlated_noise(rng: np.random.Generator, size: int, sigma: float, length: float) -> np.ndarray:
    """Stationary Gaussian noise of standard deviation ``sigma``, correlation ``length`` samples."""
    half = int(math.ceil(_TRUNCATE_SIGMAS * length))
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / length) ** 2)
    kernel *= sigma / np.sqrt(np.sum(kernel**2))  # unit-variance white in -> sigma out
    white = rng.standard_normal(size + 2 * half)
    return np.convolve(white, kernel, mode="valid")


def _instrumented(instrument: Instrument, grid_nm, reflectance, transmittance) -> tuple[np.ndarray, np.ndarray]:
    """The noiseless (R, T) that ``instrument`` reports for the spectrum on ``grid_nm``."""
    centres = instrument.wavelength_nm + instrument.offset_nm
    r = gaussian_bandpass(grid_nm, reflectance, centres, instrument.fwhm_nm)
    t = gaussian_bandpass(grid_nm, transmittance, centres, instrument.fwhm_nm)
    return r * instrument.reflectance_gain + instrument.stray_reflectance, t + instrument.stray_transmittance


def instrument_signal(instrument: Instrument, grid_nm, reflectance, transmittance) -> float:
    """How visible ``instrument``'s in-library effects (bandpass, offset) are above its noise.

    Parameters
    ----------
    instrument : Instrument
    grid_nm, reflectance, transmittance : array_like
        The engine's spectrum on a uniform grid (nm; unitless).

    Returns
    -------
    float
        chi^2 of the change they make, in noise units: sum over the reported R and T of
        ((with them - without them) / total sigma)^2, both noiseless, every other effect
        kept; 0 where it has none.  A fit that absorbs none of the change would gain this
        much chi^2 by adding them; a test with k extra parameters can only find a change
        whose chi^2 clears its penalty (the free-g loop's BIC at 5 nm, one effective point
        per 10 nm of n: 2 (10 + 2 ln(n / 2)), 44 for 822 points).  Used to read detection
        rates against the size of the effect.
    """
    if instrument.fwhm_nm == 0 and instrument.offset_nm == 0:
        return 0.0
    if instrument.total_sigma == 0:
        return float("inf")
    seen = _instrumented(instrument, grid_nm, reflectance, transmittance)
    bare = _instrumented(instrument.replace(fwhm_nm=0.0, offset_nm=0.0), grid_nm, reflectance, transmittance)
    return float(sum(np.sum((a - b) ** 2) for a, b in zip(seen, bare)) / instrument.total_sigma ** 2)


def observe(instrument: Instrument, grid_nm, reflectance, transmittance, rng: np.random.Generator):
    """What ``instrument`` reports for the spectrum (R, T) on ``grid_nm``.

    Parameters
    ----------
    instrument : Instrument
    grid_nm, reflectance, transmittance : array_like
        The engine's spectrum on a uniform grid (nm; unitless).
    rng : numpy.random.Generator
        Source of the noise: white R, white T, then (if any) correlated R and T.

    Returns
    -------
    dict
        ``wavelength_nm`` (nm); ``reflectance``, ``transmittance`` (with noise),
        ``noiseless_reflectance``, ``noiseless_transmittance``, ``noise_sigma``
        (per wavelength), all unitless.
    """
    wl = instrument.wavelength_nm
    r, t = _instrumented(instrument, grid_nm, reflectance, transmittance)
    noise = rng.normal(0.0, instrument.noise_sigma, size=(2, wl.size))
    if instrument.correlated_sigma > 0:
        for k in range(2):
            noise[k] += _correlated_noise(rng, wl.size, instrument.correlated_sigma,
                                          instrument.correlation_nm / instrument.step_nm)
    return {
        "wavelength_nm": _frozen(wl),
        "reflectance": _frozen(r + noise[0]),
        "transmittance": _frozen(t + noise[1]),
        "noiseless_reflectance": _frozen(r),
        "noiseless_transmittance": _frozen(t),
        "noise_sigma": _frozen(np.full(wl.size, instrument.total_sigma)),
    }


# --------------------------------------------------------------------------- cases and the suite


@dataclass(frozen=True, eq=False)
class SyntheticCase:
    """One synthetic measured leaf and everything that made it.

    Attributes
    ----------
    name : str
        ``<engine>-<leaf number>-<kind>``, unique within a suite.
    engine : str
        One of :data:`ENGINES`.
    leaf : str
        The leaf's id; null twins (the same leaf with and without an effect,
        the same noise) share it.
    wavelength_nm : ndarray
        nm.
    reflectance, transmittance : ndarray
        Reported R and T with noise, unitless.
    noise_sigma : ndarray
        1-sigma of the noise added at each wavelength (to R and to T alike), unitless.
    noiseless_reflectance, noiseless_transmittance : ndarray
        The same without noise, unitless.
    truth : mapping
        Concentrations in :class:`harness.model.biochemistry.LeafBiochemistry`'s
        units (chlorophyll, carotenoids, anthocyanins ug/cm2; brown arbitrary;
        water cm; dry_matter g/cm2) and the engine's parameters (iadpython:
        ``scattering`` tau_s, ``scattering_exponent``, ``g``, ``n``; PROSPECT:
        ``N``, ``alpha_deg``).
    effects : tuple of str
        Effects present (``()`` for a null): "bandpass", "offset", "gain", "stray_light".
    in_library : bool
        Whether the loop's library holds every effect present.
    effect_parameters : mapping
        The values of the effects present (``fwhm_nm``, ``offset_nm``,
        ``reflectance_gain``, ``stray_reflectance``, ``stray_transmittance``).
    instrument : Instrument
        All instrument settings, noise included.
    seed : int
        Seed of the noise Generator.
    instrument_signal : float
        :func:`instrument_signal` of the case: chi^2 of its in-library instrument
        effects in noise units (0 without one).
    """

    name: str
    engine: str
    leaf: str
    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    noise_sigma: np.ndarray
    noiseless_reflectance: np.ndarray
    noiseless_transmittance: np.ndarray
    truth: Mapping[str, float]
    effects: tuple[str, ...]
    in_library: bool
    effect_parameters: Mapping[str, float]
    instrument: Instrument
    seed: int
    instrument_signal: float = 0.0

    @property
    def is_null(self) -> bool:
        return not self.effects


_EFFECT_FIELDS = {
    "bandpass": ("fwhm_nm",), "offset": ("offset_nm",), "gain": ("reflectance_gain",),
    "stray_light": ("stray_reflectance", "stray_transmittance"),
}


def make_case(name: str, engine: str, truth: Mapping[str, float], instrument: Instrument,
              seed: int, leaf: str | None = None) -> SyntheticCase:
    """The leaf ``truth`` from ``engine`` seen through ``instrument``, noise from ``seed``."""
    grid, r, t = engine_spectrum(engine, truth)
    seen = observe(instrument, grid, r, t, np.random.default_rng(seed))
    effects = instrument.effects
    return SyntheticCase(
        name=name, engine=engine, leaf=leaf or name, truth=MappingProxyType(dict(truth)),
        effects=effects, in_library=instrument.in_library,
        effect_parameters=MappingProxyType(
            {p: getattr(instrument, p) for e in effects for p in _EFFECT_FIELDS[e]}),
        instrument=instrument, seed=int(seed), instrument_signal=instrument_signal(instrument, grid, r, t), **seen)


#: Effect kinds :func:`suite` cycles through: name -> which draws to make.
IN_LIBRARY_KINDS = ("bandpass", "offset", "bandpass+offset")
OUT_OF_LIBRARY_KINDS = ("stray_light_r", "stray_light_t", "stray_light_rt", "gain", "gain+bandpass")


def _effect_settings(kind: str, rng: np.random.Generator) -> dict[str, float]:
    """Instrument fields for one effect kind; FWHM 5-15 nm, offset 1-4 nm either way,
    stray light 0.005-0.02, gain 0.93-0.97."""
    settings = {}
    for part in kind.split("+"):
        if part == "bandpass":
            settings["fwhm_nm"] = float(rng.uniform(5.0, 15.0))
        elif part == "offset":
            settings["offset_nm"] = float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 4.0))
        elif part == "gain":
            settings["reflectance_gain"] = float(rng.uniform(0.93, 0.97))
        elif part.startswith("stray_light_"):
            which = part.removeprefix("stray_light_")
            if "r" in which:
                settings["stray_reflectance"] = float(rng.uniform(0.005, 0.02))
            if "t" in which:
                settings["stray_transmittance"] = float(rng.uniform(0.005, 0.02))
        else:
            raise ValueError(f"unknown effect kind {part!r}")
    return settings


def suite(seed: int = 0, n_null: int = 40, n_in_library: int = 36, n_out_of_library: int = 36,
          engines=ENGINES, steps_nm=(5.0,), noise_sigma: float = 0.001,
          correlated_sigma: float = 0.0, correlation_nm: float = 25.0) -> list[SyntheticCase]:
    """A generalisation suite: nulls, in-library and out-of-library effects, over the engines.

    Parameters
    ----------
    seed : int
        Everything (leaves, effect sizes, noise) follows from it.
    n_null, n_in_library, n_out_of_library : int
        Cases without effects, with effects the loop's library holds
        (:data:`IN_LIBRARY_KINDS`, cycled) and with effects it does not
        (:data:`OUT_OF_LIBRARY_KINDS`, cycled).
    engines : sequence of str
        Dealt out to the leaves in turn.
    steps_nm : sequence of float
        Wavelength steps, dealt out to the leaves in turn (nm; 400-2450 nm).
    noise_sigma, correlated_sigma, correlation_nm : float
        Noise of every case (:class:`Instrument`).

    Returns
    -------
    list of SyntheticCase
        The nulls first; then the effect cases, in-library and out-of-library
        alternating while both last.  The first ``n_null`` effect cases are
        the null twins: the same leaf (same engine, truth, grid and noise) as
        null 0, 1, ...; the rest are leaves of their own.
    """
    kinds_in = [IN_LIBRARY_KINDS[i % len(IN_LIBRARY_KINDS)] for i in range(n_in_library)]
    kinds_out = [OUT_OF_LIBRARY_KINDS[i % len(OUT_OF_LIBRARY_KINDS)] for i in range(n_out_of_library)]
    effect_kinds = []
    while kinds_in or kinds_out:
        for kinds in (kinds_in, kinds_out):
            if kinds:
                effect_kinds.append(kinds.pop(0))
    n_leaves = max(n_null, len(effect_kinds))
    children = np.random.SeedSequence(seed).spawn(n_leaves)
    leaves = []
    for k, child in enumerate(children):
        leaf_seed, effect_seed, noise_seed = (int(s.generate_state(1)[0]) for s in child.spawn(3))
        engine = engines[k % len(engines)]
        leaves.append(dict(
            id=f"{engine}-{k:03d}", engine=engine, truth=draw_leaf(engine, np.random.default_rng(leaf_seed)),
            instrument=Instrument(step_nm=steps_nm[k % len(steps_nm)], noise_sigma=noise_sigma,
                                  correlated_sigma=correlated_sigma, correlation_nm=correlation_nm),
            effect_rng=np.random.default_rng(effect_seed), noise_seed=noise_seed))
    cases = []
    for leaf in leaves[:n_null]:
        cases.append(make_case(f"{leaf['id']}-null", leaf["engine"], leaf["truth"], leaf["instrument"],
                               leaf["noise_seed"], leaf["id"]))
    for leaf, kind in zip(leaves, effect_kinds):
        instrument = leaf["instrument"].replace(**_effect_settings(kind, leaf["effect_rng"]))
        cases.append(make_case(f"{leaf['id']}-{kind}", leaf["engine"], leaf["truth"], instrument,
                               leaf["noise_seed"], leaf["id"]))
    return cases
