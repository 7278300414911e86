"""Exact slabs with dielectric faces: adding-doubling with Fresnel boundaries, tabulated.

A leaf's faces are an index step (cuticle and cell walls, n about 1.4-1.5, against
air).  PROSPECT's plate model (:mod:`harness.physics.plate`) treats the light inside
as isotropic when it meets a face; the truth depends on the angular distribution
the slab makes: light reflected back inside beyond the critical angle, and the
refraction of the exitant light.  Adding-doubling with Fresnel boundaries
(iadpython's ``Sample`` with ``n``; S. A. Prahl 1995, "The adding-doubling method",
in Optical-Thermal Response of Laser-Irradiated Tissue, Plenum, 101-129) solves
that exactly for a normal collimated beam: the slab of index ``n`` in air, no
slides, Henyey-Greenstein phase function of asymmetry g.

Tabulation: per g node (:data:`harness.physics.asymmetry_interpolation.G_NODES`)
a grid over ln(tau) x u = sqrt(1 - albedo) x n (:data:`INDEX_NODES`), read by
cubic B-splines on prefiltered coefficients (``scipy.ndimage.spline_filter``; read with
scipy's ``map_coordinates`` weights and summation, the stencil shared by every array read
at the same points, :func:`_spline_stencil`);
g between the nodes by the 4-point Lagrange rule of
:mod:`harness.physics.asymmetry_interpolation`.  The tabulated transmittance is
the total minus the analytic unscattered beam through both faces
(:func:`unscattered_transmittance`), which is added back exactly.

Error budget (tests/test_dielectric_slab.py): against iadpython slab by slab at
150 random slabs (tau 0.05-20, albedo 0-0.999, n 1.15-1.75, g 0.5) the 32 x 44 x 19
table is within 1.1e-4 in R and 1.7e-4 in T (another 40: 2.3e-4; :data:`TABLE_TOLERANCE` 3e-4; 32 x 32:
2.5e-4; index nodes 0.1 apart instead of 0.05: 1.3e-3), the largest errors at
albedo above 0.99; iadpython itself changes by less than 1e-4 from 24 to 32
quadrature points at tau 2, omega 0.9, g 0.7, n 1.45 (R 0.12402 vs 0.12401).

All fluxes are unitless fractions of the incident flux.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import iadpython
import numpy as np
from scipy.ndimage import spline_filter

from harness.model.params import MAX_OPTICAL_THICKNESS
from harness.physics.adding_doubling import single_threaded_blas
from harness.physics.asymmetry_interpolation import G_MAX, G_NODES, lagrange_weights
from harness.physics.plate import normal_fresnel_reflectance
from harness.physics.slab_table import TABLE_TAU_MIN, table_nodes
from harness.tools import stored_array

__all__ = [
    "INDEX_NODES",
    "INDEX_RANGE",
    "QUAD_PTS",
    "TABLE_TOLERANCE",
    "DielectricFaces",
    "DielectricSlabTable",
    "dielectric_slab",
    "unscattered_transmittance",
]

#: Refractive indices of the table (unitless): a leaf's faces span about 1.3-1.6.
INDEX_NODES = tuple(np.round(np.arange(1.0, 1.901, 0.05), 6))
#: Indices the table answers for (unitless); the nodes extend beyond them so that the
#: splines' end conditions stay outside.
INDEX_RANGE = (1.1, 1.8)
#: Radau points per hemisphere of iadpython's solver.
QUAD_PTS = 24
#: Largest difference between the table and iadpython slab by slab (measured, module docstring).
TABLE_TOLERANCE = 3e-4


@dataclass(frozen=True)
class DielectricFaces:
    """R and T of N slabs with dielectric faces for a normal collimated beam (unitless).

    reflectance : all light leaving the lit face, the specular reflection included.
    transmittance : all light leaving the far face, the unscattered beam included.
    unscattered_transmittance : the unscattered beam alone (both faces, every
        internal reflection of it).
    """

    reflectance: np.ndarray
    transmittance: np.ndarray
    unscattered_transmittance: np.ndarray


def unscattered_transmittance(tau, n) -> np.ndarray:
    """The unscattered beam through a slab of optical depth tau with faces of index n.

    ``(1 - r)**2 exp(-tau) / (1 - r**2 exp(-2 tau))``, r the normal Fresnel
    reflectance: the beam and its reflections between the faces (unitless).
    """
    r = normal_fresnel_reflectance(n)
    e = np.exp(-np.asarray(tau, dtype=float))
    return (1.0 - r) ** 2 * e / (1.0 - r**2 * e**2)


def dielectric_slab(tau, albedo, g: float, n: float, quad_pts: int = QUAD_PTS) -> DielectricFaces:
    """Exact R and T of slabs with faces of index ``n``, slab by slab (about 1 ms each).

    Parameters
    ----------
    tau, albedo : array_like
        Optical thickness (>= 0) and single-scattering albedo (0-1), unitless.
    g : float
        Henyey-Greenstein asymmetry, 0 <= g < 1.
    n : float
        Refractive index of the slab, >= 1; air outside.
    quad_pts : int
        Radau points per hemisphere.

    Returns
    -------
    DielectricFaces
    """
    tau, albedo = np.broadcast_arrays(np.atleast_1d(np.asarray(tau, dtype=float)),
                                      np.atleast_1d(np.asarray(albedo, dtype=float)))
    if not (np.isfinite(tau).all() and (tau >= 0).all() and ((albedo >= 0) & (albedo <= 1)).all()):
        raise ValueError("tau must be finite and >= 0, albedo in [0, 1]")
    if not (0.0 <= g < 1.0 and np.isfinite(n) and n >= 1.0):
        raise ValueError(f"need 0 <= g < 1 and n >= 1, got g = {g}, n = {n}")
    sample = iadpython.Sample(a=0.5, b=1.0, g=float(g), d=1.0, n=float(n), n_above=1.0, n_below=1.0,
                              quad_pts=int(quad_pts))
    r = np.empty(tau.size)
    t = np.empty(tau.size)
    with single_threaded_blas():  # small matrices: BLAS threads only contend
        for i, (b, a) in enumerate(zip(tau.ravel(), albedo.ravel())):
            sample.b, sample.a = float(b), float(a)
            r[i], t[i] = sample.rt()[:2]
    return DielectricFaces(r.reshape(tau.shape), t.reshape(tau.shape), unscattered_transmittance(tau, n))


def _solve_nodes(g: float, n_tau: int, n_albedo: int, quad_pts: int) -> np.ndarray:
    """[R, T - beam] at the table's nodes, shape (2, n_tau, n_albedo, n_index)."""
    log_tau, u = table_nodes(n_tau, n_albedo)
    tt, uu = np.meshgrid(np.exp(log_tau), u, indexing="ij")
    values = np.empty((2, n_tau, n_albedo, len(INDEX_NODES)))
    for k, n in enumerate(INDEX_NODES):
        faces = dielectric_slab(tt.ravel(), 1.0 - uu.ravel() ** 2, g, n, quad_pts)
        values[0, ..., k] = faces.reflectance.reshape(tt.shape)
        values[1, ..., k] = (faces.transmittance - faces.unscattered_transmittance).reshape(tt.shape)
    return values


def _stored_nodes(g: float, n_tau: int, n_albedo: int, quad_pts: int) -> np.ndarray:
    """The node values, from ``<cache>/dielectric/`` where an earlier process stored them
    (:func:`harness.tools.stored_array`; the file name holds g, the grid, the quadrature,
    the index nodes and iadpython's version)."""
    nodes = "-".join(f"{n:g}" for n in INDEX_NODES)
    name = f"g{g:.6f}_{n_tau}x{n_albedo}_q{quad_pts}_n{nodes}_iad{iadpython.__version__}.npy"
    return stored_array("dielectric", name, (2, n_tau, n_albedo, len(INDEX_NODES)),
                        lambda: _solve_nodes(g, n_tau, n_albedo, quad_pts))


@functools.lru_cache(maxsize=len(G_NODES))
def _coefficients(g: float, n_tau: int, n_albedo: int, quad_pts: int) -> tuple[np.ndarray, float]:
    """(B-spline coefficients (2, n_tau, n_albedo, n_index) of [R, T - beam], seconds) at one g."""
    start = time.perf_counter()
    values = _stored_nodes(g, n_tau, n_albedo, quad_pts)
    seconds = time.perf_counter() - start
    coefficients = np.stack([spline_filter(_padded(v), order=3, mode="mirror") for v in values])
    return coefficients, seconds


#: Ghost nodes added at each end of every axis by cubic extrapolation, so that the
#: B-splines' mirror end condition (zero slope) acts outside the table, not at its edges.
_PAD = 3


def _padded(values: np.ndarray) -> np.ndarray:
    """``values`` with :data:`_PAD` ghost nodes per end and axis, from the cubic through the 4 end nodes."""
    # Lagrange weights of nodes 0..3 at positions -1, -2, -3
    k = np.arange(1, _PAD + 1, dtype=float)[:, None]
    j = np.arange(4, dtype=float)[None, :]
    weights = np.ones((_PAD, 4))
    for m in range(4):
        weights *= np.where(j == m, 1.0, (-k - m) / np.where(j == m, 1.0, j - m))
    for axis in range(values.ndim):
        v = np.moveaxis(values, axis, 0)
        low = np.tensordot(weights, v[:4], axes=1)[::-1]
        high = np.tensordot(weights, v[::-1][:4], axes=1)
        values = np.moveaxis(np.concatenate([low, v, high]), 0, axis)
    return values


#: The 64 nodes of a tricubic B-spline read, as offsets (axis, term) from its first node, in the order
#: scipy's ``map_coordinates`` sums them (the last axis fastest).
_STENCIL_TERMS = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(4), indexing="ij")).reshape(3, 64)


def _spline_stencil(shape: tuple[int, int, int], coords: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Where and with what weights a cubic B-spline read of arrays of ``shape`` at ``coords`` (3, N)
    takes its 64 nodes: flat indices (64, N) and, per axis, each term's weight (64, N).

    The weights are those of ``scipy.ndimage.map_coordinates`` (order 3, no prefilter) in the
    same arithmetic, and :func:`_spline_read` multiplies and sums in its order, so a read equals
    ``map_coordinates`` bit for bit (``tests/test_dielectric_slab.py``) while the stencil is
    computed once for all the arrays read at the same points (two fluxes at four g nodes).
    Each coordinate c must satisfy 1 <= c < size - 2 on its axis, so that the four nodes
    floor(c) - 1 ... floor(c) + 2 exist and no edge mode acts (the table's :data:`_PAD` ghost
    nodes per end and its clipping keep every read 3 nodes inside).

    References
    ----------
    M. Unser (1999), "Splines: a perfect fit for signal and image processing", IEEE Signal
    Process. Mag. 16(6), 22-38 (the cubic B-spline's weights).
    """
    first = np.floor(coords)
    x = coords - first
    z = 1.0 - x
    weights = np.empty((4,) + coords.shape)
    weights[0] = z * z * z / 6.0
    weights[1] = (x * x * (x - 2.0) * 3.0 + 4.0) / 6.0
    weights[2] = (z * z * (z - 2.0) * 3.0 + 4.0) / 6.0
    weights[3] = 1.0 - weights[0]  # the four add to 1, and scipy takes the last as that remainder
    weights[3] -= weights[1]
    weights[3] -= weights[2]
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    flat = (strides @ _STENCIL_TERMS)[:, None] + (strides @ (first.astype(np.intp) - 1))[None, :]
    return flat, [weights[_STENCIL_TERMS[axis], axis, :] for axis in range(3)]


def _spline_read(coefficients: np.ndarray, stencil: tuple[np.ndarray, list[np.ndarray]]) -> np.ndarray:
    """The cubic B-spline of ``coefficients`` (3-D) at the stencil's points (:func:`_spline_stencil`)."""
    flat, weights = stencil
    terms = np.take(coefficients.reshape(-1), flat)
    for axis_weights in weights:  # each node's coefficient times the three weights in turn, as scipy
        terms *= axis_weights
    return np.add.reduce(terms, axis=0)  # along the first axis: term by term, in order


@dataclass(frozen=True)
class DielectricSlabTable:
    """Slabs with dielectric faces at any (tau, albedo, g <= 0.95, n in 1.1-1.8), tabulated.

    Call it with per-slab arrays; tau is clipped to [TABLE_TAU_MIN,
    MAX_OPTICAL_THICKNESS] and n to :data:`INDEX_RANGE`.  A g node's table
    takes about 18 s to build (26,752 iadpython solutions on one core); it is kept
    per process and its node values in the cache folder (:func:`harness.tools.stored_array`).

    Parameters
    ----------
    n_tau, n_albedo : int
        Nodes in ln(tau) and in u = sqrt(1 - albedo).
    quad_pts : int
        Radau points per hemisphere of the solver.
    """

    n_tau: int = 32
    n_albedo: int = 44
    quad_pts: int = QUAD_PTS

    def build_seconds(self, g: float) -> float:
        """Wall time (s) of the solver calls that built the table at the g node ``g``."""
        return _coefficients(float(g), self.n_tau, self.n_albedo, self.quad_pts)[1]

    def __call__(self, tau, albedo, g: float, n) -> DielectricFaces:
        """R and T of slabs (arrays of tau, albedo and n; one g), unitless."""
        tau, albedo, n = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (tau, albedo, n)))
        if not (np.isfinite(tau).all() and np.isfinite(albedo).all() and np.isfinite(n).all()):
            raise ValueError("tau, albedo and n must be finite")
        if not 0.0 <= g <= G_MAX:
            raise ValueError(f"g = {g} outside the tabulated range [0, {G_MAX}]")
        x0, x1 = np.log(TABLE_TAU_MIN), np.log(MAX_OPTICAL_THICKNESS)
        coords = np.stack([
            (np.log(np.clip(tau, TABLE_TAU_MIN, MAX_OPTICAL_THICKNESS)) - x0) * ((self.n_tau - 1) / (x1 - x0)),
            np.sqrt(np.clip(1.0 - albedo, 0.0, 1.0)) * (self.n_albedo - 1),
            (np.clip(n, *INDEX_RANGE) - INDEX_NODES[0]) / (INDEX_NODES[1] - INDEX_NODES[0]),
        ]).reshape(3, -1) + _PAD
        values = np.zeros((2, coords.shape[1]))
        stencil = None
        for j, w in zip(*lagrange_weights(float(g))):
            coefficients = _coefficients(float(G_NODES[j]), self.n_tau, self.n_albedo, self.quad_pts)[0]
            if stencil is None:  # every g node's table has the same shape: one stencil for all
                stencil = _spline_stencil(coefficients.shape[1:], coords)
            for c in range(2):
                values[c] += w * _spline_read(coefficients[c], stencil)
        beam = unscattered_transmittance(tau, np.clip(n, 1.0, None)).ravel()
        r = np.clip(values[0], 0.0, 1.0)
        t = np.clip(values[1], 0.0, 1.0) + beam
        return DielectricFaces(r.reshape(tau.shape), t.reshape(tau.shape), beam.reshape(tau.shape))
