"""Slab engines and the effect library of the closed loop (issue 5).

A leaf model is: concentrations -> optical depths per wavelength
(:mod:`harness.model.biochemistry`) -> one or two slabs -> a slab engine -> optional
interfaces, detector and instrument.  Each effect is a switchable component with
its own parameters (:data:`EFFECTS`); :func:`simulate` runs the chain.

Slab engines (the pluggable ``slab_model(params: LeafParams) -> ReflectanceTransmittance``)
------------------------------------------------------------------------------------------
All return :class:`SlabOptics`: hemispherical fluxes for a normal collimated beam
(``reflectance``; ``transmittance`` = diffuse + unscattered, what an integrating
sphere sees; ``unscattered_transmittance`` = exp(-tau)) and for diffuse
(isotropic-radiance) incidence (``diffuse_reflectance``,
``diffuse_transmittance``), which the adding formulas of the interfaces and of
two layers need.  The slabs are index matched (no reflection at their faces).

* :class:`RenderedSlabTable` -- POV-Ray's engine (``python -m harness loop``'s
  default): the collimated fluxes of 16 x 12 slabs at one g rendered once with
  the successive orders and an integrating sphere's detector, then read like
  the table below; diffuse-incidence fluxes by adding-doubling.
* :class:`AddingDoublingTable` -- the default engine here.  Exact multiple scattering
  by adding-doubling (iadpython, with the quadrature and delta-M corrections of
  :mod:`harness.physics.adding_doubling`), tabulated once per ``g`` on a grid of
  ln(tau) x sqrt(1 - albedo), interpolated by bicubic splines, which are sampled
  once on a 1024 x 1024 grid and read bilinearly.  A spectrum of 2051 wavelengths
  then costs about a millisecond instead of the 2-8 s of 2051 exact solutions.
  Interpolation error against the exact solver, 200 random slabs, tau 0.5-20,
  g = 0.5: 48 x 48 splines 2.5e-6 in R, 1.0e-5 in T (32 x 32: 3.2e-5, 6.6e-5);
  read bilinearly from the fine grid, 300 slabs, tau 0.05-20, g 0 / 0.5 / 0.9:
  at most 9.5e-6 in R, 1.3e-5 in T (measured 2026-12-13).  The table takes 2-5 s
  to build (about 1 ms per slab on a 2-core VM) and is cached per process (4 g).
* :func:`adding_doubling_optics` -- the same solver, slab by slab, no table
  (1-4 ms per slab): the exact check of a fitted leaf.
* :func:`single_scattering_optics` -- first order only, hemispherical fluxes by
  quadrature over the exit (and, for diffuse incidence, entrance) cosines with
  the azimuth-averaged Henyey-Greenstein phase function.  The "multiple
  scattering off" position of the multiple-scattering switch.
* :class:`PovraySlabModel` -- POV-Ray renders (``harness.render.forward.forward`` with
  ``scattering="multiple", detector="hemispherical"``) for the collimated
  fluxes; POV-Ray's scene has only a normal sun, so the diffuse-incidence fluxes
  still come from the adding-doubling table.  0.5-3 s per slab: for verifying a
  fitted leaf at a handful of wavelengths, never inside a fit.

Effects (each off unless switched on)
-------------------------------------
``multiple_scattering``  (no parameters) -- all orders (the engine: POV-Ray's
    rendered table or adding-doubling) instead of the first.
``sphere_detection``  (no parameters) -- the detector counts the unscattered
    beam in T, as an integrating sphere does (ANGERS); off, T is the diffuse part
    only, as POV-Ray's invisible light source makes it.
``surface``  (``alpha_deg``) -- a dielectric interface of refractive index
    n(lambda) (PROSPECT-D's, :mod:`harness.model.prospect_coefficients`) on both faces
    of the slab, combined with the slab by the adding formulas of a plate
    (G. G. Stokes 1862; W. A. Allen et al. 1969, J. Opt. Soc. Am. 59, 1376, as
    used by PROSPECT: Jacquemoud & Baret 1990).  The incident beam crosses the
    top interface with the transmissivity ``t_av(alpha, n)`` averaged over a
    solid angle of half-width ``alpha`` (F. Stern 1964, Appl. Opt. 3, 111;
    W. A. Allen 1973, J. Opt. Soc. Am. 63, 664; PROSPECT's alpha = 40 deg
    mimics the roughness of the leaf surface); light inside meets the faces as
    diffuse light (``t21 = t_av(90, n) / n^2``).  See :func:`add_interfaces`.
``bandpass``  (``fwhm_nm``, ``offset_nm``) -- each measured wavelength lambda_k
    is the model spectrum averaged with a Gaussian of FWHM ``fwhm_nm`` centred
    at ``lambda_k + offset_nm`` (a spectrometer's slit function and a
    wavelength-calibration shift).  Computed on the table's 1 nm grid; at the ends
    of 400-2500 nm the kernel is truncated (``mode="nearest"``).
``two_layer``  (``absorption_share``, ``scattering_share``) -- the leaf is two
    slabs (palisade above, spongy below): the upper one holds those fractions of
    tau_a and tau_s, the lower the rest, combined by flux adding
    (:func:`add_layers`).  Light between the layers is treated as diffuse (the
    two-stream assumption), so two equal halves differ from the single slab by
    the angular shape of the light between them (measured in tests/test_effects.py).

All R and T are unitless fractions of the incident flux.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np
from scipy.interpolate import RectBivariateSpline
from scipy.ndimage import gaussian_filter1d

from harness.model.biochemistry import LeafBiochemistry, optical_depths, slab_from_depths
from harness.model.params import MAX_OPTICAL_THICKNESS, LeafParams
from harness.model.prospect_coefficients import ProspectCoefficients, read_prospect_d
from harness.model.result import ReflectanceTransmittance

# --------------------------------------------------------------------------- slab optics


@dataclass(frozen=True)
class SlabOptics(ReflectanceTransmittance):
    """Hemispherical fluxes of N index-matched slabs (module docstring), unitless.

    ``reflectance``, ``transmittance``: normal collimated incidence, T including
    the unscattered beam ``unscattered_transmittance``.  ``diffuse_reflectance``,
    ``diffuse_transmittance``: isotropic-radiance incidence (T total).  The slabs
    are symmetric, so the values hold for light from either side.
    """

    unscattered_transmittance: np.ndarray = None
    diffuse_reflectance: np.ndarray = None
    diffuse_transmittance: np.ndarray = None

    def __post_init__(self):
        super().__post_init__()
        for name in ("unscattered_transmittance", "diffuse_reflectance", "diffuse_transmittance"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != self.reflectance.shape:
                raise ValueError(f"{name} shape {value.shape} differs from {self.reflectance.shape}")
            object.__setattr__(self, name, value)

    @property
    def diffuse_part_of_transmittance(self) -> np.ndarray:
        return self.transmittance - self.unscattered_transmittance


#: Tabulation grid of :class:`AddingDoublingTable`: ln(tau) from TABLE_TAU_MIN to 20.
TABLE_TAU_MIN = 0.01


def _iad_fluxes(g: float, tau: np.ndarray, albedo: np.ndarray, quad_pts: int) -> np.ndarray:
    """(N, 4): [R, T_total] for normal and [R, T] for diffuse incidence, by iadpython
    (:func:`harness.physics.adding_doubling.index_matched_fluxes`: its Radau quadrature and delta-M)."""
    from harness.physics.adding_doubling import index_matched_fluxes

    return index_matched_fluxes(g, tau, albedo, quad_pts)


#: Points per axis of the regular grid the splines are sampled on for bilinear lookup.
FINE_NODES = 1024


@functools.lru_cache(maxsize=4)
def _table(g: float, n_tau: int, n_albedo: int, quad_pts: int):
    """(fine, seconds): the bicubic splines through the adding-doubling nodes, sampled on a
    FINE_NODES^2 grid of (ln tau, u) for bilinear lookup (adds at most 7e-6 to the
    spline's error, and is 5x faster to evaluate in a fit than the splines); (4, F, F)."""
    log_tau, u = _table_nodes(n_tau, n_albedo)
    tt, uu = np.meshgrid(np.exp(log_tau), u, indexing="ij")
    start = time.perf_counter()
    values = _iad_fluxes(g, tt.ravel(), 1.0 - uu.ravel() ** 2, quad_pts).reshape(n_tau, n_albedo, 4)
    seconds = time.perf_counter() - start
    values[..., 1] -= np.exp(-tt)  # tabulate the diffuse part; the beam is added exactly
    return _sample_fine(log_tau, u, values), seconds


def _table_nodes(n_tau: int, n_albedo: int) -> tuple[np.ndarray, np.ndarray]:
    """ln(tau) and u = sqrt(1 - albedo) nodes of a slab table."""
    return (np.linspace(np.log(TABLE_TAU_MIN), np.log(MAX_OPTICAL_THICKNESS), n_tau),
            np.linspace(0.0, 1.0, n_albedo))


def _sample_fine(log_tau: np.ndarray, u: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(4, F, F): bicubic splines through ``values`` (n_tau, n_albedo, 4) on the FINE_NODES grid."""
    fine_x = np.linspace(log_tau[0], log_tau[-1], FINE_NODES)
    fine_u = np.linspace(0.0, 1.0, FINE_NODES)
    return np.stack([RectBivariateSpline(log_tau, u, values[..., k])(fine_x, fine_u) for k in range(4)])


def _lookup(fine_of: Callable[[float], np.ndarray], params: LeafParams) -> SlabOptics:
    """Slab fluxes read bilinearly from the fine grids ``fine_of(g)`` (diffuse collimated T + beam)."""
    tau, albedo = params.optical_thickness, params.albedo
    x0, x1 = np.log(TABLE_TAU_MIN), np.log(MAX_OPTICAL_THICKNESS)
    fx = (np.log(np.clip(tau, TABLE_TAU_MIN, MAX_OPTICAL_THICKNESS)) - x0) * ((FINE_NODES - 1) / (x1 - x0))
    fu = np.sqrt(np.clip(1.0 - albedo, 0.0, 1.0)) * (FINE_NODES - 1)
    out = np.empty((4, tau.size))
    for g in np.unique(params.g):
        sel = params.g == g
        out[:, sel] = _bilinear(fine_of(float(g)), fx[sel], fu[sel])
    direct = np.exp(-tau)
    out[:, tau <= 0] = np.array([[0.0], [0.0], [0.0], [1.0]])
    out = np.clip(out, 0.0, 1.0)
    return SlabOptics(out[0], out[1] + direct, direct, out[2], out[3])


def _bilinear(fine: np.ndarray, fx: np.ndarray, fu: np.ndarray) -> np.ndarray:
    """(4, N) values of ``fine`` (4, F, F) at fractional grid indices ``fx``, ``fu`` in [0, F - 1]."""
    last = fine.shape[1] - 2
    i = np.minimum(fx.astype(np.intp), last)
    j = np.minimum(fu.astype(np.intp), last)
    a, b = fx - i, fu - j
    return ((1 - a) * ((1 - b) * fine[:, i, j] + b * fine[:, i, j + 1])
            + a * ((1 - b) * fine[:, i + 1, j] + b * fine[:, i + 1, j + 1]))


@dataclass(frozen=True)
class AddingDoublingTable:
    """Tabulated exact adding-doubling (module docstring): a fast ``slab_model``.

    ``n_tau`` x ``n_albedo`` grid per distinct g, ``quad_pts`` Radau points.  Slabs
    thinner than tau = 0.01 are evaluated at 0.01 with their albedo (not reached by
    the leaf models here, whose scattering depth is >= 0.05).
    """

    n_tau: int = 48
    n_albedo: int = 48
    quad_pts: int = 32

    def build_seconds(self, g: float) -> float:
        return _table(round(float(g), 6), self.n_tau, self.n_albedo, self.quad_pts)[1]

    def __call__(self, params: LeafParams) -> SlabOptics:
        return _lookup(lambda g: _table(round(g, 6), self.n_tau, self.n_albedo, self.quad_pts)[0], params)


def adding_doubling_optics(params: LeafParams, quad_pts: int = 32) -> SlabOptics:
    """Exact adding-doubling, slab by slab (1-4 ms each): for checking fitted leaves."""
    tau, albedo = params.optical_thickness, params.albedo
    out = np.empty((tau.size, 4))
    for g in np.unique(params.g):
        sel = params.g == g
        out[sel] = _iad_fluxes(float(g), tau[sel], albedo[sel], quad_pts)
    return SlabOptics(out[:, 0], out[:, 1], np.exp(-tau), out[:, 2], out[:, 3])


# --------------------------------------------------------------------------- single scattering


def _hg(cos_angle, g):
    """Henyey-Greenstein phase function, normalised to 1 over 4 pi sr (1/sr)."""
    return (1.0 - g * g) / (4.0 * np.pi * (1.0 + g * g - 2.0 * g * cos_angle) ** 1.5)


@functools.lru_cache(maxsize=16)
def _azimuth_averaged_hg(g: float, n_mu: int, n_phi: int = 256):
    """Gauss nodes mu on (0,1), weights, and azimuth-averaged HG matrices.

    ``same[i, j] = pbar(mu_i, mu_j)`` (both directions in the same hemisphere),
    ``opposite[i, j] = pbar(-mu_i, mu_j)``; columns j run over the nodes and then
    mu = 1 (the normal beam).  1/sr.
    """
    x, w = np.polynomial.legendre.leggauss(n_mu)
    mu, weight = 0.5 * (x + 1.0), 0.5 * w
    mu0 = np.append(mu, 1.0)
    phi = (np.arange(n_phi) + 0.5) * np.pi / n_phi  # midpoint rule on (0, pi)
    sin_i = np.sqrt(1.0 - mu**2)[:, None, None]
    sin_j = np.sqrt(1.0 - mu0**2)[None, :, None]
    cross = sin_i * sin_j * np.cos(phi)[None, None, :]
    prod = mu[:, None, None] * mu0[None, :, None]
    same = _hg(prod + cross, g).mean(axis=2)
    opposite = _hg(-prod + cross, g).mean(axis=2)
    return mu, weight, same, opposite


def single_scattering_optics(params: LeafParams, n_mu: int = 32) -> SlabOptics:
    """First-order hemispherical fluxes of index-matched slabs (unitless).

    For incidence cosine mu0 (irradiance E on a plane normal to the beam) the
    once-scattered fluxes over the incident flux E mu0 are::

        R(mu0) = 2 pi omega int_0^1 pbar(-mu, mu0) mu / (mu + mu0) (1 - exp(-tau (1/mu0 + 1/mu))) dmu
        T(mu0) = 2 pi omega int_0^1 pbar(mu, mu0) mu (exp(-tau/mu) - exp(-tau/mu0)) / (mu - mu0) dmu

    (``tau exp(-tau/mu0) / mu0^2`` times ``mu`` at mu = mu0), with the
    azimuth-averaged Henyey-Greenstein phase function pbar; ``T`` gets the
    unscattered beam exp(-tau) added.  Diffuse incidence: ``2 int R(mu0) mu0 dmu0``.
    ``n_mu`` Gauss-Legendre nodes.
    """
    tau, omega = params.optical_thickness, params.albedo
    out = np.zeros((4, tau.size))
    for g in np.unique(params.g):
        sel = np.flatnonzero(params.g == g)
        mu, weight, same, opposite = _azimuth_averaged_hg(round(float(g), 6), n_mu)
        mu0 = np.append(mu, 1.0)
        t = tau[sel][:, None, None]
        m = mu[None, :, None]
        m0 = mu0[None, None, :]
        reflect = m / (m + m0) * -np.expm1(-t * (1.0 / m0 + 1.0 / m))
        diff = m - m0
        close = np.abs(diff) < 1e-9
        e_mu, e_mu0 = np.exp(-t / m), np.exp(-t / m0)
        safe = np.where(close, 1.0, diff)
        trans = m * np.where(close, t * e_mu0 / m0**2, (e_mu - e_mu0) / safe)
        r_mu0 = 2 * np.pi * np.einsum("i,kij,ij->kj", weight, reflect, opposite)
        t_mu0 = 2 * np.pi * np.einsum("i,kij,ij->kj", weight, trans, same)
        om = omega[sel]
        out[0, sel] = om * r_mu0[:, -1]
        out[1, sel] = om * t_mu0[:, -1]
        out[2, sel] = om * 2.0 * (r_mu0[:, :-1] @ (weight * mu))
        out[3, sel] = om * 2.0 * (t_mu0[:, :-1] @ (weight * mu))
    direct = np.exp(-tau)
    # diffuse incidence: the unscattered part is the exponential integral 2 E3(tau)
    from scipy.special import expn

    diffuse_direct = 2.0 * expn(3, tau)
    return SlabOptics(out[0], out[1] + direct, direct, out[2], out[3] + diffuse_direct)


# --------------------------------------------------------------------------- POV-Ray engine


@dataclass
class PovraySlabModel:
    """POV-Ray multiple scattering (hemispherical detector) as a slab engine.

    Collimated fluxes from ``harness.render.forward.forward(params, scattering="multiple",
    detector="hemispherical", **forward_kwargs)`` (diffuse T; the unscattered beam
    exp(-tau) is added here, as a sphere sees it); diffuse-incidence fluxes from
    ``diffuse_engine`` (POV-Ray's scene has only a normal sun).  ``calls`` and
    ``seconds`` count the renders' cost.
    """

    diffuse_engine: Callable[[LeafParams], SlabOptics] = field(default_factory=AddingDoublingTable)
    forward_kwargs: Mapping = field(default_factory=dict)
    calls: int = 0
    seconds: float = 0.0

    def __call__(self, params: LeafParams) -> SlabOptics:
        from harness.render.forward import forward

        start = time.perf_counter()
        result = forward(params, scattering="multiple", detector="hemispherical", **dict(self.forward_kwargs))
        self.seconds += time.perf_counter() - start
        self.calls += 1
        diffuse = self.diffuse_engine(params)
        direct = np.exp(-params.optical_thickness)
        return SlabOptics(result.reflectance, result.transmittance + direct, direct,
                          diffuse.diffuse_reflectance, diffuse.diffuse_transmittance)


@functools.lru_cache(maxsize=4)
def _rendered_fine(shape: tuple[int, int], nodes: bytes) -> np.ndarray:
    """The fine grid of a rendered table's node values (float64 bytes of ``shape`` + (4,)),
    sampled once per process however many pickled copies of the table a process gets."""
    log_tau, u = _table_nodes(*shape)
    return _sample_fine(log_tau, u, np.frombuffer(nodes).reshape(*shape, 4))


class RenderedSlabTable:
    """POV-Ray multiple scattering at one g, tabulated: the closed loop's POV-Ray engine.

    The collimated fluxes (R, diffuse T: an integrating sphere's, ``forward(...,
    scattering="multiple", detector="hemispherical")``) of ``n_tau`` x ``n_albedo``
    slabs on the grid of :class:`AddingDoublingTable` (ln tau 0.01-20 x sqrt(1 -
    albedo)) are rendered once; bicubic splines through them, sampled on the
    1024 x 1024 grid and read bilinearly, give any slab at that g in microseconds.
    The diffuse-incidence fluxes, which the interfaces and the two-layer adding
    formulas need and POV-Ray's scene (a normal sun only) does not render, are
    adding-doubling's at the same nodes.  ``nodes``: (n_tau, n_albedo, 4) values on
    :func:`_table_nodes`' grid.  The renders are cached like any other; the object
    pickles with its node values only (for Dask workers).
    """

    def __init__(self, g: float, nodes: np.ndarray, seconds: float = 0.0):
        self.g = float(g)
        self.nodes = np.ascontiguousarray(nodes, dtype=float)
        if self.nodes.ndim != 3 or self.nodes.shape[2] != 4:
            raise ValueError(f"nodes must be (n_tau, n_albedo, 4), got {self.nodes.shape}")
        self.seconds = seconds  # wall time of the build (renders, or cache reads)

    @classmethod
    def build(cls, g: float = 0.5, n_tau: int = 16, n_albedo: int = 12, quad_pts: int = 32,
              **forward_kwargs) -> "RenderedSlabTable":
        """Render the nodes (kwargs to :func:`harness.render.forward.forward`: cache, workers, scheduler)."""
        from harness.render.tabulated import rendered_values

        log_tau, u = _table_nodes(n_tau, n_albedo)
        tt, uu = (a.ravel() for a in np.meshgrid(np.exp(log_tau), u, indexing="ij"))
        albedo = 1.0 - uu**2
        start = time.perf_counter()
        rendered = rendered_values(LeafParams(tt * (1.0 - albedo), tt * albedo, g), "multiple", "hemispherical",
                                   **forward_kwargs)
        seconds = time.perf_counter() - start
        diffuse = _iad_fluxes(float(g), tt, albedo, quad_pts)
        nodes = np.stack([rendered.reflectance, rendered.transmittance, diffuse[:, 2], diffuse[:, 3]], axis=-1)
        return cls(g, nodes.reshape(n_tau, n_albedo, 4), seconds)

    def __call__(self, params: LeafParams) -> SlabOptics:
        if np.any(params.g != self.g):
            raise ValueError(f"this rendered table is for g = {self.g:g}; got g in {np.unique(params.g)}")
        fine = _rendered_fine(self.nodes.shape[:2], self.nodes.tobytes())
        return _lookup(lambda g: fine, params)

    def __repr__(self) -> str:
        return f"RenderedSlabTable(g={self.g:g}, nodes={self.nodes.shape[0]}x{self.nodes.shape[1]})"


# --------------------------------------------------------------------------- adding formulas


@dataclass(frozen=True)
class Body:
    """Fluxes of a (possibly asymmetric) stack of slabs, unitless arrays.

    ``r``: normal beam from above; ``t_diffuse``, ``t_direct``: its transmitted
    diffuse and unscattered parts; ``rd_top``, ``rd_bottom``: diffuse incidence from
    above / below; ``td``: diffuse transmittance (the same both ways).
    """

    r: np.ndarray
    t_diffuse: np.ndarray
    t_direct: np.ndarray
    rd_top: np.ndarray
    rd_bottom: np.ndarray
    td: np.ndarray

    @classmethod
    def from_slab(cls, optics: SlabOptics) -> "Body":
        return cls(optics.reflectance, optics.diffuse_part_of_transmittance, optics.unscattered_transmittance,
                   optics.diffuse_reflectance, optics.diffuse_reflectance, optics.diffuse_transmittance)


def add_layers(top: Body, bottom: Body) -> Body:
    """``top`` over ``bottom``, flux adding with diffuse light between them.

    The direct beam leaving ``top`` meets ``bottom`` as a normal beam, the rest as
    diffuse light; interreflections ``1 / (1 - rd_bottom(top) rd_top(bottom))``.
    """
    k = 1.0 / (1.0 - top.rd_bottom * bottom.rd_top)
    up = top.t_diffuse * bottom.rd_top + top.t_direct * bottom.r  # reflected by the lower layer
    r = top.r + top.td * up * k
    t_direct = top.t_direct * bottom.t_direct
    t_total = (top.t_diffuse * bottom.td + top.t_direct * (bottom.t_diffuse + bottom.t_direct)
               + up * top.rd_bottom * bottom.td * k)
    rd_top = top.rd_top + top.td * bottom.rd_top * top.td * k
    rd_bottom = bottom.rd_bottom + bottom.td * top.rd_bottom * bottom.td * k
    td = top.td * bottom.td * k
    return Body(r, t_total - t_direct, t_direct, rd_top, rd_bottom, td)


def average_transmissivity(alpha_deg: float, n) -> np.ndarray:
    """Transmissivity of a dielectric interface (air -> n) averaged over a cone of half-width alpha.

    F. Stern (1964), Appl. Opt. 3, 111; W. A. Allen (1973), J. Opt. Soc. Am. 63, 664;
    the formula of PROSPECT's ``tav`` (as in ``prosail.prospect_d.calctav``).  alpha
    = 90 deg: isotropic (diffuse) light.  Unitless.
    """
    n = np.asarray(n, dtype=float)
    n2 = n * n
    np_ = n2 + 1.0
    nm = n2 - 1.0
    a = (n + 1.0) ** 2 / 2.0
    k = -(n2 - 1.0) ** 2 / 4.0
    sa = np.sin(np.deg2rad(alpha_deg))
    if alpha_deg >= 90.0:
        b1 = 0.0
    else:
        b1 = np.sqrt((sa * sa - np_ / 2.0) ** 2 + k)
    b2 = sa * sa - np_ / 2.0
    b = b1 - b2
    ts = (k**2 / (6 * b**3) + k / b - b / 2) - (k**2 / (6 * a**3) + k / a - a / 2)
    tp1 = -2 * n2 * (b - a) / np_**2
    tp2 = -2 * n2 * np_ * np.log(b / a) / nm**2
    tp3 = n2 * (1 / b - 1 / a) / 2
    tp4 = 16 * n2**2 * (n2**2 + 1) * np.log((2 * np_ * b - nm**2) / (2 * np_ * a - nm**2)) / (np_**3 * nm**2)
    tp5 = 16 * n2**3 * (1.0 / (2 * np_ * b - nm**2) - 1 / (2 * np_ * a - nm**2)) / np_**3
    return (ts + tp1 + tp2 + tp3 + tp4 + tp5) / (2 * sa**2)


def add_interfaces(body: Body, n, alpha_deg: float = 40.0):
    """(R, T, T_unscattered) of ``body`` between two dielectric faces of index n.

    Plate model of Allen et al. (1969) / Stokes (1862) as in PROSPECT, with a
    scattering body in place of PROSPECT's absorbing plate:

    * top face, from outside: transmits ``t_alpha = t_av(alpha, n)`` of the beam,
      reflects the rest; from inside (diffuse light): ``t21 = t_av(90, n) / n^2``,
      ``r21 = 1 - t21``.
    * bottom face from inside: the same ``r21``, ``t21`` for diffuse light; the
      unscattered beam meets it at normal incidence, ``r0 = ((n - 1)/(n + 1))^2``.
    * body + bottom face first (B), then the top face over B; light reflected
      between the faces and the body is treated as diffuse.

    ``T_unscattered`` is the part of T that was never scattered nor reflected
    (what :data:`EFFECTS` ``sphere_detection`` adds).  Unitless arrays.
    """
    n = np.asarray(n, dtype=float)
    t_alpha = average_transmissivity(alpha_deg, n)
    t21 = average_transmissivity(90.0, n) / n**2
    r21 = 1.0 - t21
    r0 = ((n - 1.0) / (n + 1.0)) ** 2
    kb = 1.0 / (1.0 - body.rd_bottom * r21)
    back = r21 * body.t_diffuse + r0 * body.t_direct  # reflected up by the bottom face
    t_b = t21 * body.t_diffuse + (1.0 - r0) * body.t_direct + back * body.rd_bottom * t21 * kb
    r_b = body.r + back * body.td * kb
    rd_b = body.rd_top + body.td * r21 * body.td * kb
    td_b = body.td * t21 * kb
    kt = 1.0 / (1.0 - r21 * rd_b)
    reflectance = (1.0 - t_alpha) + t_alpha * r_b * t21 * kt
    transmittance = t_alpha * t_b + t_alpha * r_b * r21 * td_b * kt
    unscattered = t_alpha * (1.0 - r0) * body.t_direct
    return reflectance, transmittance, unscattered


def bandpass(spectrum: np.ndarray, grid_nm: np.ndarray, wavelength_nm: np.ndarray,
             fwhm_nm: float, offset_nm: float) -> np.ndarray:
    """Gaussian slit function of FWHM ``fwhm_nm`` centred at lambda + ``offset_nm``.

    ``spectrum`` is on the uniform ``grid_nm``; returns values at ``wavelength_nm``.
    """
    step = float(grid_nm[1] - grid_nm[0])
    sigma = fwhm_nm / (2.0 * np.sqrt(2.0 * np.log(2.0))) / step
    smooth = gaussian_filter1d(spectrum, sigma, mode="nearest", truncate=5.0) if sigma > 1e-3 else spectrum
    return np.interp(np.asarray(wavelength_nm) + offset_nm, grid_nm, smooth)


# --------------------------------------------------------------------------- the effect library


@dataclass(frozen=True)
class Effect:
    """One switchable effect: its parameters with defaults, bounds and typical scales."""

    name: str
    description: str
    defaults: Mapping[str, float] = field(default_factory=dict)
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    scales: Mapping[str, float] = field(default_factory=dict)

    @property
    def parameters(self) -> tuple[str, ...]:
        return tuple(self.defaults)


EFFECTS: Mapping[str, Effect] = MappingProxyType({
    "multiple_scattering": Effect(
        "multiple_scattering", "all orders of scattering (adding-doubling) instead of the first"),
    "sphere_detection": Effect(
        "sphere_detection", "the detector counts the unscattered beam in T (integrating sphere)"),
    "surface": Effect(
        "surface", "Fresnel interfaces of index n(lambda) on both faces (PROSPECT's plate model)",
        {"alpha_deg": 40.0}, {"alpha_deg": (5.0, 89.0)}, {"alpha_deg": 20.0}),
    "bandpass": Effect(
        "bandpass", "Gaussian instrument bandpass and wavelength offset",
        {"fwhm_nm": 3.0, "offset_nm": 0.0}, {"fwhm_nm": (0.05, 40.0), "offset_nm": (-10.0, 10.0)},
        {"fwhm_nm": 5.0, "offset_nm": 2.0}),
    "two_layer": Effect(
        "two_layer", "two slabs with different shares of absorption and scattering (leaf asymmetry)",
        {"absorption_share": 0.5, "scattering_share": 0.5},
        {"absorption_share": (0.02, 0.98), "scattering_share": (0.02, 0.98)},
        {"absorption_share": 0.2, "scattering_share": 0.2}),
})


def effect_parameters(effects) -> dict[str, float]:
    """Default parameters of the switched-on ``effects``, keyed ``effect.parameter``."""
    out = {}
    for name in effects:
        if name not in EFFECTS:
            raise ValueError(f"unknown effect {name!r}; known: {sorted(EFFECTS)}")
        for p, v in EFFECTS[name].defaults.items():
            out[f"{name}.{p}"] = v
    return out


@dataclass(frozen=True)
class Simulation:
    """Modelled R and T at the requested wavelengths (unitless) and what made them."""

    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    effects: tuple[str, ...]


def simulate(
    leaf: LeafBiochemistry,
    wavelength_nm,
    effects=(),
    effect_params: Mapping[str, float] | None = None,
    *,
    engine: Callable[[LeafParams], SlabOptics] | None = None,
    coefficients: ProspectCoefficients | None = None,
) -> Simulation:
    """R and T of ``leaf`` at ``wavelength_nm`` with the switched-on ``effects``.

    ``effect_params``: ``{"effect.parameter": value}``, defaults from :data:`EFFECTS`.
    ``engine``: the multiple-scattering slab model, used when ``multiple_scattering``
    is on (default :class:`AddingDoublingTable`; or :class:`RenderedSlabTable`,
    :class:`PovraySlabModel`); with it off the slab is :func:`single_scattering_optics`.
    """
    effects = tuple(effects)
    values = effect_parameters(effects)
    for key, value in (effect_params or {}).items():
        if key not in values:
            raise ValueError(f"parameter {key!r} belongs to no switched-on effect ({sorted(values)})")
        values[key] = float(value)
    table = coefficients or read_prospect_d()
    wl = np.asarray(wavelength_nm, dtype=float)
    if "bandpass" in effects:  # the 1 nm grid around the requested wavelengths
        margin = 5.0 * values["bandpass.fwhm_nm"] + abs(values["bandpass.offset_nm"]) + 2.0
        keep = (table.wavelength_nm >= wl.min() - margin) & (table.wavelength_nm <= wl.max() + margin)
        sub = _subtable(table, keep)
    else:  # the requested wavelengths only (coefficients interpolated linearly between nm)
        sub = table.at(wl)
    grid = sub.wavelength_nm
    tau_a, tau_s = optical_depths(leaf, sub)
    if "multiple_scattering" not in effects:
        engine = single_scattering_optics
    elif engine is None:
        engine = _default_engine()
    if "two_layer" in effects:
        fa, fs = values["two_layer.absorption_share"], values["two_layer.scattering_share"]
        top = slab_from_depths(fa * tau_a, fs * tau_s, leaf.g, leaf.thickness)
        low = slab_from_depths((1 - fa) * tau_a, (1 - fs) * tau_s, leaf.g, leaf.thickness)
        both = engine(LeafParams(np.concatenate([top.sigma_a, low.sigma_a]),
                                 np.concatenate([top.sigma_s, low.sigma_s]), leaf.g, leaf.thickness))
        n = grid.size
        halves = [SlabOptics(*(getattr(both, a)[s] for a in (
            "reflectance", "transmittance", "unscattered_transmittance", "diffuse_reflectance",
            "diffuse_transmittance"))) for s in (slice(0, n), slice(n, None))]
        body = add_layers(Body.from_slab(halves[0]), Body.from_slab(halves[1]))
    else:
        body = Body.from_slab(engine(slab_from_depths(tau_a, tau_s, leaf.g, leaf.thickness)))
    if "surface" in effects:
        r, t, t_unscattered = add_interfaces(body, sub.refractive_index, values["surface.alpha_deg"])
    else:
        r, t, t_unscattered = body.r, body.t_diffuse + body.t_direct, body.t_direct
    if "sphere_detection" not in effects:
        t = t - t_unscattered
    if "bandpass" in effects:
        fwhm, offset = values["bandpass.fwhm_nm"], values["bandpass.offset_nm"]
        r = bandpass(r, grid, wl, fwhm, offset)
        t = bandpass(t, grid, wl, fwhm, offset)
    return Simulation(wl, np.asarray(r), np.asarray(t), effects)


@functools.lru_cache(maxsize=1)
def _default_engine() -> AddingDoublingTable:
    return AddingDoublingTable()


def _subtable(table: ProspectCoefficients, keep: np.ndarray) -> ProspectCoefficients:
    if keep.all():
        return table
    return ProspectCoefficients(table.wavelength_nm[keep], table.refractive_index[keep],
                                MappingProxyType({k: v[keep] for k, v in table.specific.items()}),
                                table.source)
