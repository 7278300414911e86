"""Adding-doubling oracle for multiple scattering: the exact reference for the slab.

This wraps the adding-doubling solver of S. A. Prahl's ``iadpython`` (version
0.5.3, MIT licence, https://github.com/scottprahl/iadpython; the method:
S. A. Prahl, M. J. C. van Gemert, A. J. Welch (1993), "Determining the optical
properties of turbid media by using the adding-doubling method", Applied Optics
32, 559-568; H. C. van de Hulst (1980), Multiple Light Scattering, vol. 1,
Academic Press; W. J. Wiscombe (1977), "The delta-M method", J. Atmos. Sci. 34,
1408-1422).

Geometry: the one of :mod:`harness.physics.single_scattering`, all orders of scattering.
A horizontally infinite homogeneous slab of thickness ``d`` with absorption and
scattering coefficients ``sigma_a`` and ``sigma_s`` (1/length, the length unit of
``d``), optical thickness ``tau = (sigma_a + sigma_s) d`` and single-scattering
albedo ``omega = sigma_s / (sigma_a + sigma_s)`` (both unitless), a
Henyey-Greenstein phase function of asymmetry ``g``, index-matched boundaries
(refractive index 1 inside and outside, no glass slides: nothing reflects at the
faces), lit from above by a collimated beam of irradiance ``E`` at normal
incidence.

What comes out (all unitless fractions of the incident flux ``E``):

* ``reflectance``: all light leaving the lit face, integrated over the upper
  hemisphere (iadpython's UR1).  With index-matched faces it is all scattered.
* ``transmittance``: the *diffuse* transmittance, all light leaving the far face
  integrated over the lower hemisphere *minus* the unscattered beam.  POV-Ray's
  light source is invisible to its detector rays, so the unscattered beam is never
  seen there; light scattered exactly forward (the delta-M peak below) is counted.
* ``unscattered_transmittance``: the direct beam ``exp(-tau)``.  iadpython's UT1
  includes it (measured: with ``omega = 0`` its UT1 is ``exp(-tau)`` to 3e-8 at
  32 points, and UR1 is 0), so
  ``reflectance + transmittance + unscattered_transmittance + absorptance = 1``.

These are hemispherical fluxes, *not* the nadir radiance factors of
:mod:`harness.physics.single_scattering` and of the POV-Ray detectors; the nadir factors
``pi L(mu = 1) / E`` come from :func:`slab_nadir_adding_doubling`, which returns
them only where they are converged (for ``-0.5 <= g <= 0.7`` or so, see there).

How iadpython is used, and three corrections to it:

* ``Sample.rt_matrices()`` doubles a thin starting layer up to ``tau`` and returns
  the reflection and transmission matrices ``R[i, j]``, ``T[i, j]`` over the
  quadrature cosines ``nu``; ``Sample.UX1_and_UXU`` integrates column ``j = -1``
  (incidence along ``nu = 1``, the normal) into UR1 and UT1.  The matrix element
  ``R[i, -1]`` is the reflected radiance along ``nu_i`` per unit incident flux in
  iadpython's units (a flux is ``int L 2 nu d nu``), which makes it exactly the
  reflectance factor ``pi L / E``: a Lambertian white has ``L = 1`` there.
* Quadrature.  iadpython 0.5.3's Radau rule (``iadpython.quadrature.radau``)
  evaluates Legendre polynomials in the monomial basis; its weights are wrong by
  3e-4 at 32 points (polynomial moments off by 5e-5) and useless at 64 (moments
  off by 0.5; NaN at 128).  :func:`harness.physics.quadrature.radau_quadrature`
  computes the same rule in the Legendre basis (moments exact to 1e-14 up to 256
  points) and replaces it.
  Radau includes ``nu = 1``, so the normal is a quadrature direction.
* Delta-M.  iadpython truncates the phase function at ``quad_pts`` Legendre terms
  and moves the rest, ``f = g**quad_pts``, into a forward peak (Wiscombe).  That is
  right for ``g > 0`` only; for ``g < 0`` the remainder is a *backward* peak, and a
  forward one of weight ``0.9**32 = 0.034`` at ``g = -0.9`` made the transmittance
  of thin, weakly scattering slabs 21% high (11% without it, below).  Here the
  truncation is :mod:`harness.physics.phase`'s, the one the successive orders use:
  ``g <= 0`` without a peak (plain Legendre series), ``g > 0`` with delta-M.
* Unscattered beam.  The doubling carries the direct beam with a small error of
  its own (the starting layer is a rational approximation of ``exp(-d)``: 3e-8
  absolute at 32 points).  The diffuse transmittance subtracts exactly that
  numerical beam (the same doubling with ``omega = 0``), then adds the delta-M peak
  ``exp(-(1 - omega f) tau) - exp(-tau)`` in closed form, so that it stays
  accurate relative to itself when it is tiny (thick back-scattering slabs).

Convergence (``python benchmarks/adding_doubling_convergence.py`` prints it; 150
slabs: g in {-0.9, -0.5, 0, 0.5, 0.9, 0.99} x tau in {0.01, 0.1, 1, 5, 20} x omega
in {0.1, 0.5, 0.9, 0.99, 1}): the largest absolute change of the hemispherical R
and diffuse T over the 25 slabs of each g when the quadrature doubles, with
iadpython 0.5.3:

    g        16 -> 32 points       32 -> 64 points
    -0.9     R 5.3e-4  T 5.7e-4    R 3.5e-5  T 4.2e-5
    -0.5     R 3.0e-7  T 4.9e-7    R 4.0e-9  T 3.1e-8
     0       R 5.4e-7  T 5.8e-7    R 4.7e-9  T 3.2e-8
     0.5     R 2.9e-7  T 5.1e-7    R 3.7e-9  T 3.2e-8
     0.9     R 5.2e-5  T 2.6e-5    R 3.1e-6  T 2.8e-6
     0.99    R 1.3e-4  T 1.3e-4    R 2.7e-5  T 2.6e-5

so the default ``quad_pts = 32`` is within 1e-4 (4.2e-5 at worst) of 64 points
for every ``g`` in ``[-0.9, 0.99]`` and ``tau <= 20``; 16 points are not, for
``|g| = 0.9`` and up.  More than 64 points are refused: iadpython then starts from
its first-order ("infinitesimal generator") layer, whose error (about 1e-5, seen
from 64 to 128 points) exceeds the quadrature error.  Checks against exact
solutions are in tests/test_adding_doubling.py (thin-slab single scattering,
Chandrasekhar's H-function for semi-infinite isotropic slabs, the conservative
diffusion asymptote, energy conservation).

For ``g < 0`` the absolute error is as above, but the transmittance of strongly
back-scattering thin slabs is small and its relative error large: 11% at g = -0.9
and tau = 1e-3 (``T ~ 2e-5 omega``), 1% at tau = 1; within 5e-4 for g >= -0.5.

Time: one ``n x n`` matrix doubling per factor of 2 in ``tau`` (twice: with and
without scattering), in a Python loop over the slabs (iadpython is not
vectorised): 1-4 ms per slab at 32 points, 4-8x that at 64, and 17-27 ms for the
nadir function (which solves at 32 and 64 points) on two cores; the benchmark
prints its own.  That is with OpenBLAS on one thread, which the solver sets for
itself (:func:`single_threaded_blas`): with OpenBLAS's default two threads on a
busy 2-core machine the same slabs took 27x longer (the matrices are small, and
threads only contend).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
from dataclasses import dataclass

import iadpython
import numpy as np

from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance
from harness.physics.phase import delta_m_fraction, delta_m_moments, delta_m_scaling, phase_matrix
from harness.physics.quadrature import radau_quadrature
from harness.physics.single_scattering import slab_single_scattering

__all__ = [
    "DEFAULT_QUAD_PTS",
    "MAX_QUAD_PTS",
    "MIN_QUAD_PTS",
    "AddingDoublingResult",
    "NadirAddingDoublingResult",
    "index_matched_fluxes",
    "single_threaded_blas",
    "slab_adding_doubling",
    "slab_nadir_adding_doubling",
    "stacked_slabs_fluxes",
    "truncated_first_order_nadir",
]

#: Quadrature points used unless told otherwise (convergence in the module docstring).
DEFAULT_QUAD_PTS = 32
#: Most quadrature points accepted (beyond, iadpython's starting layer is first order).
MAX_QUAD_PTS = 64
#: Fewest quadrature points accepted.
MIN_QUAD_PTS = 2


@dataclass(frozen=True)
class AddingDoublingResult(ReflectanceTransmittance):
    """Hemispherical R and diffuse T of N slabs, plus the unscattered beam (unitless).

    ``reflectance``: total reflected flux / incident flux.  ``transmittance``:
    transmitted flux minus the unscattered beam, / incident flux.
    ``unscattered_transmittance``: ``exp(-tau)``.  ``quad_pts``: the quadrature
    points (per hemisphere) that produced them.
    """

    unscattered_transmittance: np.ndarray
    quad_pts: int

    def __post_init__(self):
        super().__post_init__()
        unscattered = np.asarray(self.unscattered_transmittance, dtype=float)
        if unscattered.shape != self.reflectance.shape:
            raise ValueError(
                f"unscattered_transmittance shape {unscattered.shape} differs from "
                f"reflectance shape {self.reflectance.shape}"
            )
        object.__setattr__(self, "unscattered_transmittance", unscattered)

    @property
    def total_transmittance(self) -> np.ndarray:
        """Diffuse plus unscattered transmittance (iadpython's UT1), unitless."""
        return self.transmittance + self.unscattered_transmittance

    @property
    def absorptance(self) -> np.ndarray:
        """Fraction of the incident flux absorbed in the slab, unitless."""
        return 1.0 - self.reflectance - self.total_transmittance


@dataclass(frozen=True)
class NadirAddingDoublingResult(ReflectanceTransmittance):
    """Nadir reflectance and transmittance factors ``pi L(mu=1) / E`` of N slabs.

    The unscattered beam is not included.  A value is NaN where it is not
    converged (:func:`slab_nadir_adding_doubling`: doubling the quadrature from
    ``quad_pts // 2`` to ``quad_pts`` changed it by more than the tolerance, or
    the truncated phase function misses the first order).  ``reflectance_change``
    and ``transmittance_change`` hold the absolute changes on doubling, for every
    slab.  ``quad_pts``: the points that produced the values.
    """

    reflectance_change: np.ndarray
    transmittance_change: np.ndarray
    quad_pts: int


class _IndexMatchedSlab(iadpython.Sample):
    """iadpython's Sample with the corrected quadrature and delta-M (module docstring)."""

    def __init__(self, quad_pts: int):
        super().__init__(a=0.0, b=1.0, g=0.0, quad_pts=quad_pts)
        nu, weight = radau_quadrature(quad_pts)
        self.nu = nu
        self.twonuw = 2.0 * nu * weight

    def a_delta_M(self):
        """Delta-M albedo (the peak is taken out of the scattering), unitless."""
        return delta_m_scaling(self.a, self.b, delta_m_fraction(self.g, self.quad_pts))[0]

    def b_delta_M(self):
        """Delta-M optical thickness, unitless."""
        return delta_m_scaling(self.a, self.b, delta_m_fraction(self.g, self.quad_pts))[1]

    def set_optics(self, albedo: float, optical_thickness: float, g: float):
        """Set omega, tau and g; the redistribution matrices are rebuilt when g changes."""
        self.a = float(albedo)
        self.b = float(optical_thickness)
        if self.hp is None or float(g) != self.g:
            # iadpython's redistribution matrices h(nu_i, +-nu_j), 4 pi times the
            # truncated phase function (iadpython.hg_legendre for g >= 0, vectorised)
            self.g = float(g)
            moments = delta_m_moments(self.g, self.quad_pts)[1]
            self.hp = phase_matrix(moments, self.nu, self.nu)
            self.hm = phase_matrix(moments, self.nu, -self.nu)


def _collimated_columns(slab: _IndexMatchedSlab):
    """R and T matrices' columns for incidence along the normal (last column)."""
    r, _, t, _ = slab.rt_matrices()
    return r[:, -1].copy(), t[:, -1].copy()


def _numerical_direct_beam(slab: _IndexMatchedSlab) -> np.ndarray:
    """The T column of the same doubling without scattering: iadpython's direct beam.

    Same starting thickness and number of doublings as the scattering slab (both
    follow the delta-M thickness), so it is exactly the unscattered part of its T.
    """
    albedo, tau = slab.a, slab.b
    slab.a, slab.b = 0.0, slab.b_delta_M()
    try:
        _, t0 = _collimated_columns(slab)
    finally:
        slab.a, slab.b = albedo, tau
    return t0


def _one_slab(slab: _IndexMatchedSlab, albedo: float, tau: float, g: float) -> np.ndarray:
    """[R, T_diffuse, R_nadir, T_nadir] of one slab (unitless; see the module docstring)."""
    if tau <= 0.0:
        return np.zeros(4)
    slab.set_optics(albedo, tau, g)
    r, t = _collimated_columns(slab)
    t_direct = _numerical_direct_beam(slab)
    t_scattered = t - t_direct
    peak = math.exp(-slab.b_delta_M()) - math.exp(-tau)
    return np.array(
        [
            slab.twonuw @ r,
            slab.twonuw @ t_scattered + peak,
            r[-1],
            t_scattered[-1],
        ]
    )


def _check_quad_pts(quad_pts) -> int:
    if isinstance(quad_pts, bool) or int(quad_pts) != quad_pts:
        raise ValueError(f"quad_pts must be an integer, got {quad_pts!r}")
    if not MIN_QUAD_PTS <= quad_pts <= MAX_QUAD_PTS:
        raise ValueError(
            f"quad_pts must lie in [{MIN_QUAD_PTS}, {MAX_QUAD_PTS}], got {quad_pts}"
        )
    return int(quad_pts)


def _openblas_thread_controls() -> list[tuple]:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process.

    numpy and scipy each bundle their own OpenBLAS, with differently prefixed
    symbols; they are found through /proc/self/maps (Linux).  Empty elsewhere or
    for other BLAS libraries, which then run as configured.
    """
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower()})
    except OSError:
        return []
    controls = []
    for path in paths:
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas", "openblas"):
            for suffix in ("", "64_", "_64_"):
                getter = getattr(library, f"{prefix}_get_num_threads{suffix}", None)
                setter = getattr(library, f"{prefix}_set_num_threads{suffix}", None)
                if getter is not None and setter is not None:
                    controls.append((getter, setter))
                    break
            else:
                continue
            break
    return controls


@contextlib.contextmanager
def single_threaded_blas():
    """Run OpenBLAS on one thread inside the block, then restore its thread counts.

    iadpython's matrices are at most 64 x 64; OpenBLAS threads on them only
    contend, and on a busy 2-core machine made the oracle 27x slower (module
    docstring).  Same effect as ``OPENBLAS_NUM_THREADS=1``, for this block only.
    """
    controls = _openblas_thread_controls()
    saved = [getter() for getter, _ in controls]
    for _, setter in controls:
        setter(1)
    try:
        yield
    finally:
        for (_, setter), count in zip(controls, saved):
            setter(count)


def _evaluate(params: LeafParams, quad_pts: int) -> np.ndarray:
    """(N, 4) array of [R, T_diffuse, R_nadir, T_nadir], slabs grouped by g."""
    slab = _IndexMatchedSlab(_check_quad_pts(quad_pts))
    albedo, tau = params.albedo, params.optical_thickness
    out = np.empty((len(params), 4))
    with single_threaded_blas():
        for i in np.argsort(params.g, kind="stable"):
            out[i] = _one_slab(slab, albedo[i], tau[i], params.g[i])
    return out


def index_matched_fluxes(g: float, tau, albedo, quad_pts: int = DEFAULT_QUAD_PTS) -> np.ndarray:
    """Hemispherical fluxes of index-matched slabs of one asymmetry, normal and diffuse light.

    The corrected slab of this module (Radau quadrature, delta-M).

    Parameters
    ----------
    g : float
        Henyey-Greenstein asymmetry of every slab, unitless.
    tau, albedo : array_like, shape (N,)
        Optical thickness and single-scattering albedo, unitless.
    quad_pts : int
        Radau points per hemisphere (2 to 64).

    Returns
    -------
    ndarray, shape (N, 4)
        Unitless.  Columns: reflectance and *total* transmittance (diffuse +
        unscattered beam) for a normal collimated beam, then reflectance and
        total transmittance for diffuse (isotropic-radiance) incidence, i.e. the
        R and T matrices weighted by ``2 nu w`` over the incidence cosines.  A
        slab with tau <= 0 gives [0, 1, 0, 1].

    Raises
    ------
    ValueError
        If ``tau`` and ``albedo`` differ in shape, or ``quad_pts`` is out of range.
    """
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    albedo = np.atleast_1d(np.asarray(albedo, dtype=float))
    if tau.shape != albedo.shape:
        raise ValueError(f"tau {tau.shape} and albedo {albedo.shape} differ in shape")
    slab = _IndexMatchedSlab(_check_quad_pts(quad_pts))
    out = np.zeros((tau.size, 4))
    with single_threaded_blas():
        for i, (t, w) in enumerate(zip(tau, albedo)):
            if t <= 0.0:
                out[i] = [0.0, 1.0, 0.0, 1.0]
                continue
            slab.set_optics(w, t, g)
            r, _, tt, _ = slab.rt_matrices()
            urx = slab.twonuw @ r
            utx = slab.twonuw @ tt
            out[i] = [urx[-1], utx[-1], slab.twonuw @ urx, slab.twonuw @ utx]
    return out


def slab_adding_doubling(
    params: LeafParams, quad_pts: int = DEFAULT_QUAD_PTS
) -> AddingDoublingResult:
    """Hemispherical reflectance, diffuse and unscattered transmittance, all orders.

    Parameters
    ----------
    params : LeafParams
        N slabs in the geometry of the module docstring.
    quad_pts : int
        Radau points per hemisphere (2 to 64).

    Returns
    -------
    AddingDoublingResult
        Unitless fractions of the incident flux, shape (N,).

    References
    ----------
    Prahl, van Gemert and Welch (1993); Wiscombe (1977) (module docstring).
    """
    values = _evaluate(params, quad_pts)
    return AddingDoublingResult(
        reflectance=values[:, 0],
        transmittance=values[:, 1],
        unscattered_transmittance=np.exp(-params.optical_thickness),
        quad_pts=int(quad_pts),
    )


def stacked_slabs_fluxes(g: float, tau, albedo, quad_pts: int = DEFAULT_QUAD_PTS) -> np.ndarray:
    """Exact hemispherical fluxes of a stack of index-matched slabs for a normal beam.

    Each layer's reflection and transmission matrices (the corrected slab of this
    module) are combined by iadpython's matrix adding (``iadpython.add_layers``,
    the adding equations of van de Hulst 1980 over the quadrature directions), so the
    light between the layers keeps its angular distribution: the reference for the
    loop's ``two_layer`` effect, which treats that light as diffuse
    (:func:`harness.physics.plate.add_layers`).

    Parameters
    ----------
    g : float
        Henyey-Greenstein asymmetry of every layer, unitless.
    tau, albedo : array_like, shape (N, L)
        Optical thickness (> 0) and single-scattering albedo of each of L layers, top
        first, for N stacks; unitless.
    quad_pts : int
        Radau points per hemisphere (2 to 64).

    Returns
    -------
    ndarray, shape (N, 2)
        Reflectance and total transmittance (diffuse + unscattered beam), unitless.

    References
    ----------
    van de Hulst (1980); Prahl, van Gemert and Welch (1993) (module docstring).
    """
    tau = np.atleast_2d(np.asarray(tau, dtype=float))
    albedo = np.atleast_2d(np.asarray(albedo, dtype=float))
    if tau.shape != albedo.shape:
        raise ValueError(f"tau {tau.shape} and albedo {albedo.shape} differ in shape")
    if not np.all(tau > 0) or not np.all((albedo >= 0) & (albedo <= 1)):
        raise ValueError("layers need tau > 0 and albedo in [0, 1]")
    slab = _IndexMatchedSlab(_check_quad_pts(quad_pts))
    out = np.zeros((tau.shape[0], 2))
    with single_threaded_blas():
        for i in range(tau.shape[0]):
            slab.set_optics(albedo[i, 0], tau[i, 0], g)
            r, _, t, _ = slab.rt_matrices()
            # a homogeneous layer looks the same from either side (R01 = R10, T01 = T10); the
            # stack above does not, so both of its sides are carried
            r_down, r_up, t_down, t_up = r, r, t, t
            for k in range(1, tau.shape[1]):
                slab.set_optics(albedo[i, k], tau[i, k], g)
                r2, _, t2, _ = slab.rt_matrices()
                r_down, r_up, t_down, t_up = iadpython.add_layers(slab, r_down, r_up, t_down, t_up, r2, r2, t2, t2)
            out[i] = [slab.twonuw @ r_down[:, -1], slab.twonuw @ t_down[:, -1]]
    return out


def truncated_first_order_nadir(params: LeafParams, n_terms: int) -> ReflectanceTransmittance:
    """First-order nadir factors of the delta-M slab that the adding-doubling solves.

    The closed form of :mod:`harness.physics.single_scattering` with the truncated
    phase function (:func:`harness.physics.phase.delta_m_moments`, ``4 pi p*`` at
    +-1 from :func:`harness.physics.phase.phase_matrix`) and the delta-M albedo and
    thickness (:func:`harness.physics.phase.delta_m_scaling`).  Compared with the
    exact first order it measures the error that the truncation makes in the
    nadir radiance.

    Parameters
    ----------
    params : LeafParams
        N slabs.
    n_terms : int
        Legendre terms of the truncation (the quadrature points).

    Returns
    -------
    ReflectanceTransmittance
        Nadir factors ``pi L / E`` of the first order, unitless, shape (N,).

    References
    ----------
    Wiscombe (1977).
    """
    albedo, tau = params.albedo, params.optical_thickness
    r = np.empty(len(params))
    t = np.empty(len(params))
    for i, g in enumerate(params.g):
        peak, moments = delta_m_moments(g, n_terms)
        a, b = delta_m_scaling(albedo[i], tau[i], peak)
        # 4 pi p*(mu_out, mu_in) for straight back (+1, -1) and straight through (-1, -1)
        backward, forward = phase_matrix(moments, [1.0, -1.0], [-1.0])[:, 0] / 4.0
        r[i] = backward * a * -math.expm1(-2.0 * b) / 2.0
        t[i] = forward * a * b * math.exp(-b)
    return ReflectanceTransmittance(reflectance=r, transmittance=t)


def slab_nadir_adding_doubling(
    params: LeafParams,
    quad_pts: int = MAX_QUAD_PTS,
    rtol: float = 1e-3,
    atol: float = 1e-8,
) -> NadirAddingDoublingResult:
    """Nadir reflectance and transmittance factors ``pi L(mu = 1) / E``, where converged.

    What the POV-Ray detectors see: radiance scattered straight up out of the lit
    face and straight down out of the far face (unscattered beam excluded), over
    the radiance ``E / pi`` of a Lambertian white, all orders of scattering.  They
    are iadpython's matrix elements ``R[-1, -1]`` and ``T[-1, -1]`` minus the
    direct beam (Radau quadrature has the node ``nu = 1``, so no interpolation).

    Delta-M moves the forward peak of the phase function, ``g**quad_pts`` of the
    scattering, into the unscattered beam, which removes it from the nadir
    radiance, and the truncated Legendre series is least accurate at exactly
    backward and forward scattering.  Fluxes do not mind; the nadir radiance
    converges only as the truncation vanishes.  Measured change from 32 to 64
    points over tau 0.01-20 and omega 0.1-1: |g| <= 0.6, 1e-5 relative; g = 0.7,
    1e-3; g = 0.8, 5e-2; g = 0.9, 30%; g = -0.9 without delta-M, worse.  So a
    value is returned only where both

    * it changes by at most ``atol + rtol * |value|`` from ``quad_pts // 2`` to
      ``quad_pts`` points, and
    * the truncated first order (:func:`truncated_first_order_nadir`) is within
      ``rtol * |exact|`` of the exact first order
      (:func:`harness.physics.single_scattering.slab_single_scattering`),

    and is NaN elsewhere: no value is produced for strongly peaked phase functions.
    The tolerance is mainly relative because the truncation error is relative (an
    absolute one of 1e-4 lets through any value of a weakly scattering slab);
    ``atol`` covers the absolute noise of the nadir transmittance, about 1e-10,
    left by subtracting the direct beam (of order ``quad_pts**2``) from ``T[-1, -1]``.
    The default ``rtol`` of 1e-3 is 5x inside the project's 0.5% tolerance; thin
    slabs (tau 1e-3) change by 3e-4 from 32 to 64 points even for g = 0.

    Parameters
    ----------
    params : LeafParams
        N slabs.
    quad_pts : int
        Radau points per hemisphere of the values (4 to 64); the check runs at half.
    rtol, atol : float
        Relative and absolute (unitless) tolerances of both checks above.

    Returns
    -------
    NadirAddingDoublingResult
        Unitless, shape (N,); NaN where not converged.
    """
    quad_pts = _check_quad_pts(quad_pts)
    fine = _evaluate(params, quad_pts)[:, 2:]
    coarse = _evaluate(params, _check_quad_pts(quad_pts // 2))[:, 2:]
    change = np.abs(fine - coarse)
    exact = slab_single_scattering(params)
    truncated = truncated_first_order_nadir(params, quad_pts)
    first_order_error = np.abs(
        np.column_stack(
            [
                truncated.reflectance - exact.reflectance,
                truncated.transmittance - exact.transmittance,
            ]
        )
    )
    exact_first = np.abs(np.column_stack([exact.reflectance, exact.transmittance]))
    converged = (change <= atol + rtol * np.abs(fine)) & (
        first_order_error <= rtol * exact_first
    )
    values = np.where(converged, fine, np.nan)
    return NadirAddingDoublingResult(
        reflectance=values[:, 0],
        transmittance=values[:, 1],
        reflectance_change=change[:, 0],
        transmittance_change=change[:, 1],
        quad_pts=quad_pts,
    )
