"""Exact multiple scattering of index-matched slabs, tabulated: the fast slab engine.

:class:`AddingDoublingTable` solves slabs by adding-doubling (iadpython with the
quadrature and delta-M corrections of :mod:`harness.physics.adding_doubling`) on a
grid of ln(tau) x u, ``u = sqrt(1 - albedo)``, once per ``g``; bicubic splines
through the nodes are sampled once on a ``FINE_NODES`` x ``FINE_NODES`` grid and
read bilinearly.  A spectrum of 2051 wavelengths then costs about a millisecond
instead of the seconds of 2051 exact solutions.  :func:`adding_doubling_optics`
is the same solver slab by slab (1-4 ms each), the exact check of a fitted leaf.
The grid helpers (:func:`table_nodes`, :func:`sample_fine`, :func:`lookup`) also
serve the POV-Ray table of :mod:`harness.render.slab_table`.

Error budget (tests/test_effects.py holds the table to 3e-5 of the exact solver):
against the exact solver on 200 random slabs, tau 0.5-20, g = 0.5, the 48 x 48
splines are within 2.5e-6 in R and 1.0e-5 in T (32 x 32: 3.2e-5, 6.6e-5); read
bilinearly from the fine grid, on 300 slabs, tau 0.05-20, g 0 / 0.5 / 0.9, within
9.5e-6 in R and 1.3e-5 in T.  A table takes 2-5 s to build (about 1 ms a slab on
two cores) and is cached per process (up to 16 values of g: every node of
:mod:`harness.physics.asymmetry_interpolation`).

All fluxes are unitless fractions of the incident flux (:class:`SlabOptics`).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import iadpython
import numpy as np
from scipy.interpolate import RectBivariateSpline

from harness.model.params import MAX_OPTICAL_THICKNESS, LeafParams
from harness.model.result import SlabOptics
from harness.physics.adding_doubling import index_matched_fluxes
from harness.tools import stored_array

__all__ = [
    "FINE_NODES",
    "TABLE_TAU_MIN",
    "AddingDoublingTable",
    "adding_doubling_optics",
    "weighted_lookup",
    "lookup",
    "sample_fine",
    "table_nodes",
]

#: Tabulation grid of :class:`AddingDoublingTable`: ln(tau) from TABLE_TAU_MIN to 20.
TABLE_TAU_MIN = 0.01
#: Points per axis of the regular grid the splines are sampled on for bilinear lookup.
FINE_NODES = 1024


def table_nodes(n_tau: int, n_albedo: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes of a slab table.

    Parameters
    ----------
    n_tau, n_albedo : int
        Nodes per axis.

    Returns
    -------
    log_tau : ndarray, shape (n_tau,)
        ln(tau), evenly spaced from ln(TABLE_TAU_MIN) to ln(MAX_OPTICAL_THICKNESS).
    u : ndarray, shape (n_albedo,)
        ``sqrt(1 - albedo)``, evenly spaced on [0, 1] (unitless).
    """
    return (np.linspace(np.log(TABLE_TAU_MIN), np.log(MAX_OPTICAL_THICKNESS), n_tau),
            np.linspace(0.0, 1.0, n_albedo))


def sample_fine(log_tau: np.ndarray, u: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Bicubic splines through a table's node values, sampled on the fine grid.

    Parameters
    ----------
    log_tau, u : ndarray
        The nodes (:func:`table_nodes`).
    values : ndarray, shape (n_tau, n_albedo, 4)
        [R, diffuse T] for normal and [R, T] for diffuse incidence at the nodes.

    Returns
    -------
    ndarray, shape (FINE_NODES, FINE_NODES, 4)
        The splines on an even grid over the same ranges of ln(tau) and u, the
        four fluxes of a grid point side by side (one cache line per bilinear
        corner).  Reading it bilinearly adds at most 7e-6 to the splines' error
        and is 5x faster in a fit than evaluating the splines.
    """
    fine_x = np.linspace(log_tau[0], log_tau[-1], FINE_NODES)
    fine_u = np.linspace(0.0, 1.0, FINE_NODES)
    return np.ascontiguousarray(
        np.stack([RectBivariateSpline(log_tau, u, values[..., k])(fine_x, fine_u) for k in range(4)], axis=-1))


def lookup(fine_of: Callable[[float], np.ndarray], params: LeafParams) -> SlabOptics:
    """Slab fluxes read bilinearly from fine grids.

    Parameters
    ----------
    fine_of : callable
        ``fine_of(g)`` is the fine grid (:func:`sample_fine`) of asymmetry g.
    params : LeafParams
        N slabs; tau is clipped to [TABLE_TAU_MIN, MAX_OPTICAL_THICKNESS]
        (a slab of tau <= 0 gives R = 0, T = 1).

    Returns
    -------
    SlabOptics
        Unitless, shape (N,); the unscattered beam ``exp(-tau)`` is added to the
        tabulated diffuse part of the collimated T exactly.
    """
    return weighted_lookup(lambda g: ((1.0, fine_of(g)),), params)


def weighted_lookup(grids_of: Callable[[float], Sequence[tuple[float, np.ndarray]]],
                    params: LeafParams) -> SlabOptics:
    """Slab fluxes as weighted sums of bilinear reads from several fine grids.

    Parameters
    ----------
    grids_of : callable
        ``grids_of(g)`` gives ``(weight, fine grid)`` pairs whose weights sum to 1
        (the interpolation in g of :mod:`harness.physics.asymmetry_interpolation`;
        one pair of weight 1 for a table at g itself).
    params : LeafParams
        As :func:`lookup`.

    Returns
    -------
    SlabOptics
        As :func:`lookup`; each grid's read is clipped to [0, 1] before it is
        weighted, so the sum equals the weighted sum of :func:`lookup` on each grid.
    """
    tau, albedo = params.optical_thickness, params.albedo
    x0, x1 = np.log(TABLE_TAU_MIN), np.log(MAX_OPTICAL_THICKNESS)
    fx = (np.log(np.clip(tau, TABLE_TAU_MIN, MAX_OPTICAL_THICKNESS)) - x0) * ((FINE_NODES - 1) / (x1 - x0))
    fu = np.sqrt(np.clip(1.0 - albedo, 0.0, 1.0)) * (FINE_NODES - 1)
    direct = np.exp(-tau)
    empty = tau <= 0
    out = np.zeros((tau.size, 4))  # a slab's four fluxes side by side, as in the grids
    one_g = bool((params.g == params.g[0]).all())
    for g in params.g[:1] if one_g else np.unique(params.g):
        # one g (a fit's every call): whole arrays, not boolean-mask copies; the same numbers
        sel = slice(None) if one_g else params.g == g
        corners = _corners(fx[sel], fu[sel])
        empty_here = empty[sel]
        any_empty = empty_here.any()
        total = out if one_g else np.zeros((corners[1].shape[0], 4))
        for weight, fine in grids_of(float(g)):
            values = _bilinear(fine, *corners)
            if any_empty:
                values[empty_here] = (0.0, 0.0, 0.0, 1.0)
            np.clip(values, 0.0, 1.0, out=values)
            values *= weight
            total += values
        if not one_g:
            out[sel] = total
    out = out.T.copy()  # (4, N), each flux contiguous
    return SlabOptics(out[0], out[1] + direct, direct, out[2], out[3])


def _corners(fx: np.ndarray, fu: np.ndarray):
    """Flat indices of the four corners in a (F, F) grid, one after the other, the fractions
    along each axis and their complements (computed once for every grid read at these points)."""
    last = FINE_NODES - 2
    i = np.minimum(fx.astype(np.intp), last)
    j = np.minimum(fu.astype(np.intp), last)
    flat = i * FINE_NODES + j
    # the fractions repeated for the four fluxes: (N, 4) arrays like the rows, whose products then
    # run as one loop instead of one short loop per slab
    a, b = (np.repeat((f - k)[:, None], 4, axis=1) for f, k in ((fx, i), (fu, j)))
    return np.concatenate((flat, flat + 1, flat + FINE_NODES, flat + FINE_NODES + 1)), a, b, 1 - a, 1 - b


def _bilinear(fine: np.ndarray, corners: np.ndarray, a: np.ndarray, b: np.ndarray, ma: np.ndarray,
              mb: np.ndarray) -> np.ndarray:
    """(N, 4) values of ``fine`` (F, F, 4) at the corners of :func:`_corners`:
    ``ma (mb r00 + b r01) + a (mb r10 + b r11)``, computed in place."""
    # one np.take of the four corners' rows (a third faster than grid[k] for the loop's 400-800 slabs)
    r00, r01, r10, r11 = np.take(fine.reshape(-1, 4), corners, axis=0).reshape(4, -1, 4)
    low = np.multiply(mb, r00)
    low += np.multiply(b, r01)
    low *= ma
    high = np.multiply(mb, r10)
    high += np.multiply(b, r11)
    high *= a
    low += high
    return low


@functools.lru_cache(maxsize=16)  # every g node of harness.physics.asymmetry_interpolation
def _table(g: float, n_tau: int, n_albedo: int, quad_pts: int):
    """(fine grid, seconds): the adding-doubling table of one g and its build time."""
    log_tau, u = table_nodes(n_tau, n_albedo)
    tt, uu = np.meshgrid(np.exp(log_tau), u, indexing="ij")
    start = time.perf_counter()
    name = f"g{g:.6f}_{n_tau}x{n_albedo}_q{quad_pts}_iad{iadpython.__version__}.npy"
    values = stored_array("adding-doubling", name, (n_tau, n_albedo, 4), lambda: index_matched_fluxes(
        g, tt.ravel(), 1.0 - uu.ravel() ** 2, quad_pts).reshape(n_tau, n_albedo, 4))
    seconds = time.perf_counter() - start
    values[..., 1] -= np.exp(-tt)  # tabulate the diffuse part; the beam is added exactly
    return sample_fine(log_tau, u, values), seconds


@dataclass(frozen=True)
class AddingDoublingTable:
    """Tabulated exact adding-doubling (module docstring): a fast slab engine.

    Call it with a :class:`LeafParams` for its :class:`SlabOptics`.  Slabs
    thinner than tau = TABLE_TAU_MIN are evaluated there with their albedo (not
    reached by the leaf models here, whose scattering depth is >= 0.05).
    A g's node values (a few seconds of iadpython) are kept in the cache folder
    (:func:`harness.tools.stored_array`), its fine grid per process.

    Parameters
    ----------
    n_tau, n_albedo : int
        Nodes per distinct g (:func:`table_nodes`).
    quad_pts : int
        Radau points per hemisphere of the solver.
    """

    n_tau: int = 48
    n_albedo: int = 48
    quad_pts: int = 32

    def build_seconds(self, g: float) -> float:
        """Wall time (s) of the solver calls that built the table of ``g``."""
        return _table(round(float(g), 6), self.n_tau, self.n_albedo, self.quad_pts)[1]

    def fine_of(self, g: float) -> np.ndarray:
        """The fine grid (:func:`sample_fine`) of asymmetry ``g``, built on first use."""
        return _table(round(float(g), 6), self.n_tau, self.n_albedo, self.quad_pts)[0]

    def __call__(self, params: LeafParams) -> SlabOptics:
        return lookup(self.fine_of, params)


def adding_doubling_optics(params: LeafParams, quad_pts: int = 32) -> SlabOptics:
    """Exact adding-doubling, slab by slab: for checking fitted leaves.

    Parameters
    ----------
    params : LeafParams
        N slabs.
    quad_pts : int
        Radau points per hemisphere.

    Returns
    -------
    SlabOptics
        Unitless, shape (N,).
    """
    tau, albedo = params.optical_thickness, params.albedo
    out = np.empty((tau.size, 4))
    for g in np.unique(params.g):
        sel = params.g == g
        out[sel] = index_matched_fluxes(float(g), tau[sel], albedo[sel], quad_pts)
    return SlabOptics(out[:, 0], out[:, 1], np.exp(-tau), out[:, 2], out[:, 3])
