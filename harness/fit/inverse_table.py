"""An inverse lookup table (R, T) -> parameters, exact at its nodes: inversion without a model call.

HyperBlend 0.2 (Riihiaho, Lind and Pölönen 2023) replaces the per-wavelength optimisation by
functions of the target.  Interpolating fitted points (:class:`harness.fit.surfaces.ParameterTable`)
is only as good as their agreement on one branch of the degenerate solution set:
two measurements pin two of the three physical parameters, and neighbouring fits
stop at different places along the valley.  This table removes the degeneracy by
construction and puts each node exactly on the model:

1. **Branches of fixed asymmetry.**  For each of ``branches`` values of g, (tau_a,
   tau_s) -> (R, T) is a map of two numbers to two.  It is sampled once (one
   forward call) on a grid uniform in ``s = ln(1 + tau / TAU_0) / ln(1 + tau_max / TAU_0)``.
2. **Nodes on a warped regular grid of (R, T)**, uniform in ``u = ln(1 + R / C) /
   ln(1 + 1 / C)`` (and the same for T), because the inverse changes fastest at
   small R and T.  Each node's s comes from linear interpolation on the
   triangulated samples, then Newton's method at fixed g (finite-difference
   Jacobian) puts it on the model; a node that does not reach ``node_tol`` in R
   and T, or leaves the parameterisation's reach, is dropped from that branch.
3. **The branch per cell from an a-posteriori check.**  The model is evaluated
   at each cell's centre with the bilinear value of every branch; the cell keeps
   the branch that lands nearest the centre's (R, T).  Near a fold of one branch's
   map (a forward-scattering slab whose nadir T first rises, then falls, with
   tau_s) another branch takes over.

A query is a bilinear interpolation of the kept branch's four corners: no model
call, about 0.1 ms for a batch of 200.  Targets in a cell no branch covers (out of
the model's reach, or in a band along the edge of reach thinner than a cell) get
the value of the covered cell whose centre is nearest in (R, T), at the point of
that cell nearest them in the warped grid, and
:meth:`InverseTable.inside` says which targets those are.  A covered cell's
check at its centre stays in :attr:`InverseTable.cell_error`: it is largest
(up to 0.15 for single scattering) at very low R with forward scattering, where
the map folds and every branch is steep, and those cells still beat their
covered neighbours (measured: the nearest well-checked cell was 0.1-0.6 off there).

The reported parameters are one preimage of the target, the one on the kept
branch: any point of the valley gives the same R and T, and HyperBlend 0.2's
comparison, like this one, scores R and T.

References
----------
.. [1] Riihiaho, K. A., Lind, L., Pölönen, I. (2023).  HyperBlend leaf simulator:
   improvements on simulation speed, generalizability, and parameterization.
   Journal of Applied Remote Sensing 17(3), 038505.  Its neural network is about 200
   times faster than its optimisation at 2-4 times the error (the project's README).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import Delaunay, cKDTree

from harness.fit.inversion import ForwardModel, in_reach, into_reach
from harness.model.hyperblend import Parameterisation, parameterisation as get_parameterisation

__all__ = ["InverseTable", "TAU_0", "WARP_C", "depths"]

#: Optical depth (dimensionless) below which the sampling in s is close to linear in tau.
TAU_0 = 0.01
#: R or T factor below which the node grid is close to linear in R or T.
WARP_C = 0.01
#: Finite-difference step of the Newton refinement, in s.
NEWTON_STEP = 1e-6
#: Added to a completed cell's centre error when branches are ranked (larger than any R or T error).
COMPLETED_RANK = 10.0
#: Largest Newton step, in s (keeps an iterate on its sheet of a folded map).
NEWTON_MAX_STEP = 0.05


def depths(s, tau_max: float) -> np.ndarray:
    """Optical depths tau (dimensionless) at sampling coordinates s, clipped to [0, 1] (0 to tau_max)."""
    return TAU_0 * np.expm1(np.minimum(np.maximum(s, 0.0), 1.0) * np.log1p(tau_max / TAU_0))


def _complete_parallelograms(corners: np.ndarray) -> np.ndarray:
    """(N, 4, 2) corners (00, 10, 01, 11) with a single missing corner filled so that the cell is a
    parallelogram: the bilinear value is then the plane through the other three.  A cell on the edge of
    a branch's image (the conservative slab, tau_a = 0, for one) keeps the half its three nodes span."""
    missing = ~np.isfinite(corners).all(axis=2)
    one = missing.sum(axis=1) == 1
    out = corners.copy()
    c00, c10, c01, c11 = (corners[:, k] for k in range(4))
    for k, fill in enumerate((c10 + c01 - c11, c00 + c11 - c01, c00 + c11 - c10, c10 + c01 - c00)):
        rows = one & missing[:, k]
        out[rows, k] = fill[rows]
    return out


def _warp(x, c: float = WARP_C) -> np.ndarray:
    return np.log1p(np.maximum(x, 0.0) / c) / np.log1p(1.0 / c)  # maximum, not clip: a query's overhead


def _unwarp(u, c: float = WARP_C) -> np.ndarray:
    return c * np.expm1(np.asarray(u, dtype=float) * np.log1p(1.0 / c))


@dataclass(frozen=True, eq=False)
class InverseTable:
    """(R, T) -> parameters by bilinear interpolation of exact nodes; build with :meth:`build`.

    Attributes
    ----------
    parameterisation : Parameterisation
        The coordinates the table returns.
    tau_max : float
        Largest optical depth tau_a and tau_s (dimensionless) of the sampled slabs.
    cells : int
        Cells per axis of the node grid (nodes - 1); cell (i, j) is entry i * cells + j of the arrays below.
    bilinear : ndarray of shape (cells**2, 4, 2)
        s = (s_a, s_s) in each cell as k0 + a k1 + b k2 + a b k3 (a, b the position in
        the cell along warped R and T), from the corners on the cell's branch.
    g : ndarray of shape (cells**2,)
        Henyey-Greenstein asymmetry of each cell's branch.
    cell_error : ndarray of shape (cells**2,)
        The model's max(|dR|, |dT|) at the cell's centre on the cell's branch; inf where no branch covers it.
    completed : ndarray of bool, shape (cells**2,)
        Whether the cell's branch had three of its four nodes, the fourth filled to make a parallelogram.
    fallback : ndarray of shape (cells**2,)
        The covered cell whose centre is nearest in (R, T) (the cell itself where covered).
    build_s : float
        Wall time of :meth:`build`, s.
    evaluations : int
        Model evaluations of :meth:`build`.
    """

    parameterisation: Parameterisation
    tau_max: float
    cells: int
    bilinear: np.ndarray
    g: np.ndarray
    cell_error: np.ndarray
    completed: np.ndarray
    fallback: np.ndarray
    build_s: float = 0.0
    evaluations: int = 0

    @classmethod
    def build(cls, parameterisation: Parameterisation | str, *, model: ForwardModel, branches: int = 20,
              samples: int = 200, nodes: int = 401, newton_iterations: int = 4, node_tol: float = 1e-6) -> "InverseTable":
        """Sample the model on each branch of fixed g, put the nodes on it, keep the best branch per cell.

        Parameters
        ----------
        parameterisation : {"hyperblend", "physical"} or Parameterisation
            The coordinates the table returns; its search box bounds tau and g.
        model : callable
            Forward model (:class:`harness.fit.inversion.ForwardModel`), called about
            ``3 newton_iterations + 3`` times per branch with up to ``nodes**2`` slabs.
        branches : int
            Values of g, evenly spaced over the search box's g.
        samples : int
            Samples per axis of s_a and s_s on each branch.
        nodes : int
            Nodes per axis of the warped (R, T) grid.
        newton_iterations : int
            Newton steps at each node.
        node_tol : float
            Largest max(|dR|, |dT|) (dimensionless) at which a node is kept.

        Returns
        -------
        InverseTable
        """
        if branches < 1 or samples < 2 or nodes < 2:
            raise ValueError(f"need branches >= 1, samples >= 2 and nodes >= 2, got {branches}, {samples}, {nodes}")
        p = get_parameterisation(parameterisation)
        t0 = time.perf_counter()
        # q at every corner of the search box: the depths and asymmetries it can reach
        pick = np.array(np.meshgrid(*[[0, 1]] * p.size, indexing="ij")).reshape(p.size, -1).T
        q_box = p.physical(np.where(pick == 1, p.search_upper, p.search_lower))
        tau_max = float(q_box[:, :2].max(axis=0).min())
        g_values = np.linspace(q_box[:, 2].min(), q_box[:, 2].max(), branches)
        evaluations = 0

        def physical(s, g):
            return np.column_stack([depths(s, tau_max), np.full(len(s), g)])

        def rt(s, g):
            # a Newton iterate can pass HyperBlend's reach: evaluated on its edge, then dropped as out of reach
            nonlocal evaluations
            evaluations += len(s)
            out = model(p.to_leaf(p.from_physical(into_reach(p, physical(s, g)))))
            return np.column_stack([out.reflectance, out.transmittance])

        axis = np.linspace(0.0, 1.0, samples)
        sampled = np.column_stack([a.reshape(-1) for a in np.meshgrid(axis, axis, indexing="ij")])
        node = _unwarp(np.linspace(0.0, 1.0, nodes))
        y_nodes = np.column_stack([a.reshape(-1) for a in np.meshgrid(node, node, indexing="ij")])
        mid = _unwarp((np.arange(nodes - 1) + 0.5) / (nodes - 1))
        y_mid = np.column_stack([a.reshape(-1) for a in np.meshgrid(mid, mid, indexing="ij")])
        eye = np.eye(2)

        best_error = np.full((nodes - 1) ** 2, np.inf)
        best_completed = np.zeros((nodes - 1) ** 2, bool)
        best_corners = np.full(((nodes - 1) ** 2, 4, 2), np.nan)
        best_g = np.full((nodes - 1) ** 2, np.nan)
        for g in g_values:
            keep = in_reach(p, physical(sampled, g))
            images = rt(sampled[keep], g)
            finite = np.isfinite(images).all(axis=1)
            s_nodes = LinearNDInterpolator(Delaunay(images[finite]), sampled[keep][finite])(y_nodes)
            on = np.flatnonzero(np.isfinite(s_nodes).all(axis=1))
            s, y = s_nodes[on], y_nodes[on]
            for _ in range(newton_iterations):
                f0 = rt(s, g)
                jac = np.stack([(rt(s + NEWTON_STEP * eye[j], g) - f0) / NEWTON_STEP for j in range(2)], axis=2)
                with np.errstate(all="ignore"):
                    step = np.linalg.solve(jac + 1e-14 * eye, (y - f0)[..., None])[..., 0]
                step = np.where(np.isfinite(step), step, 0.0)
                step *= np.minimum(1.0, NEWTON_MAX_STEP / np.maximum(np.abs(step).max(axis=1, keepdims=True), 1e-300))
                s = np.clip(s + step, 0.0, 1.0)
            good = (np.abs(rt(s, g) - y).max(axis=1) <= node_tol) & in_reach(p, physical(s, g))
            s_nodes[:] = np.nan
            s_nodes[on[good]] = s[good]
            grid = s_nodes.reshape(nodes, nodes, 2)
            nodal = np.stack([grid[:-1, :-1], grid[1:, :-1], grid[:-1, 1:], grid[1:, 1:]], axis=2).reshape(-1, 4, 2)
            completed = ~np.isfinite(nodal).all(axis=(1, 2))
            corners = _complete_parallelograms(nodal)
            covered = np.flatnonzero(np.isfinite(corners).all(axis=(1, 2)))
            if covered.size == 0:
                continue
            centre = corners[covered].mean(axis=1)
            error = np.full(len(corners), np.inf)
            error[covered] = np.abs(rt(centre, g) - y_mid[covered]).max(axis=1)
            # a cell with four nodes on one branch beats any completed one: the plane of a completed
            # cell is an extrapolation in its missing corner's half, which the centre does not check
            better = error + COMPLETED_RANK * completed < best_error + COMPLETED_RANK * best_completed
            best_error[better], best_corners[better], best_g[better] = error[better], corners[better], g
            best_completed[better] = completed[better]
        shape = (nodes - 1, nodes - 1)
        uncovered = ~np.isfinite(best_error).reshape(shape)
        if uncovered.all():
            raise ValueError("no branch of the inverse table reached any node: is the model finite?")
        # the nearest covered cell in (R, T) itself: the warp's cells are far from square
        covered = np.flatnonzero(~uncovered.reshape(-1))
        fallback = covered[cKDTree(y_mid[covered]).query(y_mid)[1]]
        c00, c10, c01, c11 = (best_corners[:, k] for k in range(4))
        bilinear = np.stack([c00, c10 - c00, c01 - c00, c11 - c10 - c01 + c00], axis=1)
        return cls(p, tau_max, nodes - 1, bilinear, best_g, best_error, best_completed, fallback,
                   time.perf_counter() - t0, evaluations)

    def save(self, path) -> None:
        """Write the table to ``path`` (NumPy ``.npz``); :meth:`load` reads it back."""
        np.savez(path, parameterisation=self.parameterisation.name, tau_max=self.tau_max, cells=self.cells,
                 bilinear=self.bilinear, g=self.g, cell_error=self.cell_error, completed=self.completed,
                 fallback=self.fallback, build_s=self.build_s, evaluations=self.evaluations)

    @classmethod
    def load(cls, path) -> "InverseTable":
        """A table written by :meth:`save`."""
        with np.load(path) as data:
            return cls(get_parameterisation(str(data["parameterisation"])), float(data["tau_max"]), int(data["cells"]),
                       data["bilinear"], data["g"], data["cell_error"], data["completed"], data["fallback"],
                       float(data["build_s"]), int(data["evaluations"]))

    def _warped(self, reflectance, transmittance) -> tuple[np.ndarray, np.ndarray]:
        """(2, W) warped (R, T) in cell units and (2, W) the cell index along each."""
        u = _warp(np.stack([np.ravel(reflectance), np.ravel(transmittance)]).astype(float)) * self.cells
        return u, np.minimum(np.where(np.isfinite(u), u, 0.0).astype(int), self.cells - 1)

    def inside(self, reflectance, transmittance) -> np.ndarray:
        """Whether each (R, T) (dimensionless factors) lies in a cell a branch covers."""
        u, index = self._warped(reflectance, transmittance)
        nonnegative = (np.ravel(reflectance) >= 0) & (np.ravel(transmittance) >= 0)
        inside = nonnegative & np.isfinite(u).all(axis=0) & (u <= self.cells).all(axis=0)
        index[:, ~inside] = 0
        return inside & np.isfinite(self.cell_error[index[0] * self.cells + index[1]])

    def physical(self, reflectance, transmittance) -> np.ndarray:
        """(W, 3) q = (tau_a, tau_s, g) for targets R, T (dimensionless factors)."""
        u, index = self._warped(reflectance, transmittance)
        finite = np.isfinite(u).all(axis=0)
        index[:, ~finite] = 0
        cell = self.fallback[index[0] * self.cells + index[1]]
        i, j = np.divmod(cell, self.cells)
        a = np.minimum(np.maximum(u[0] - i, 0.0), 1.0)[:, None]
        b = np.minimum(np.maximum(u[1] - j, 0.0), 1.0)[:, None]
        k = self.bilinear[cell]
        s = k[:, 0] + a * k[:, 1] + b * (k[:, 2] + a * k[:, 3])  # a completed cell's plane can leave [0, 1]
        # a bilinear value between corners in HyperBlend's reach can pass it by a hair
        q = into_reach(self.parameterisation, np.column_stack([depths(s, self.tau_max), self.g[cell]]))
        q[~finite] = np.nan
        return q

    def __call__(self, reflectance, transmittance) -> np.ndarray:
        """(W, n) parameters for targets R, T (dimensionless factors), inside the search box."""
        p = self.parameterisation
        q = self.physical(reflectance, transmittance)
        x = p.clip(p.from_physical(q))
        x[~np.isfinite(q).all(axis=1)] = np.nan  # from_physical fills HyperBlend's mix factor where q is NaN
        return x
