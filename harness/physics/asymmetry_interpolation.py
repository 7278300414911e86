"""Slab fluxes at any Henyey-Greenstein asymmetry g from tables at a few g.

The slab engines of the closed loop tabulate R and T over optical thickness and
albedo at one g each (:class:`harness.physics.slab_table.AddingDoublingTable`,
:class:`harness.render.slab_table.RenderedSlabTable`).  A leaf whose g is a fitted
parameter needs every g in [0, 0.95]: the fluxes at fixed (tau, albedo) are read
from the engines at the :data:`G_NODES` and interpolated by the 4-point Lagrange
polynomial in ``x = -ln(1 - g)``, the variable in which the fluxes vary most
evenly (the forward peak sharpens as g -> 1; the similarity parameter
``(1 - g) tau_s`` is ``exp(-x) tau_s``).

Measured against exact adding-doubling (iadpython, 32 quadrature points) at 40
random slabs (tau 0.05-20, albedo 0-0.999) and g 0.12, 0.58, 0.83, 0.885, 0.94,
with exact values at the nodes: the largest error of the 11-node interpolation
is 1.6e-4 in R and T for a normal beam, 6e-5 for diffuse incidence (8 nodes:
7.5e-4; interpolating in g itself instead of x: about 2 times worse).
"""

from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np

from harness.model.params import LeafParams
from harness.model.result import SlabOptics
from harness.physics.slab_table import weighted_lookup

__all__ = ["G_NODES", "G_MAX", "lagrange_weights", "AsymmetryInterpolated"]

#: Asymmetries at which the engines are tabulated (unitless), denser where x = -ln(1 - g) grows
#: fast; 0.5, the declared model's fixed g, is a node, so that model reads one table exactly.
G_NODES = (0.0, 0.2, 0.4, 0.5, 0.6, 0.7, 0.78, 0.85, 0.9, 0.93, 0.95)
#: Largest g the interpolation covers (the fit's bound; extrapolation is refused).
G_MAX = G_NODES[-1]

#: Asymmetries whose node weights and grids an engine keeps (a fit evaluates a few g many times).
_GRID_CACHE_SIZE = 256

_FIELDS = ("reflectance", "transmittance", "unscattered_transmittance", "diffuse_reflectance",
           "diffuse_transmittance")


def _x(g):
    return -np.log1p(-np.asarray(g, dtype=float))


def lagrange_weights(g: float, nodes: Sequence[float] = G_NODES) -> tuple[np.ndarray, np.ndarray]:
    """The 4 nodes around ``g`` and their Lagrange weights in ``x = -ln(1 - g)``.

    Parameters
    ----------
    g : float
        Asymmetry, ``nodes[0] <= g <= nodes[-1]``.
    nodes : sequence of float
        Ascending tabulated asymmetries, at least 4.

    Returns
    -------
    indices : numpy.ndarray of int, shape (4,)
        Indices into ``nodes``.
    weights : numpy.ndarray, shape (4,)
        Weights summing to 1; exactly one 1 when ``g`` is a node.
    """
    nodes = np.asarray(nodes, dtype=float)
    if nodes.size < 4 or np.any(np.diff(nodes) <= 0):
        raise ValueError("need at least 4 ascending g nodes")
    if not nodes[0] <= g <= nodes[-1]:
        raise ValueError(f"g = {g} outside the tabulated range [{nodes[0]}, {nodes[-1]}]")
    hit = np.flatnonzero(nodes == g)
    if hit.size:
        return np.array([hit[0]]), np.array([1.0])
    k = int(np.searchsorted(nodes, g))
    lo = min(max(k - 2, 0), nodes.size - 4)
    idx = np.arange(lo, lo + 4)
    xn, x = _x(nodes[idx]), float(_x(g))
    w = np.array([np.prod([(x - xn[m]) / (xn[j] - xn[m]) for m in range(4) if m != j]) for j in range(4)])
    return idx, w


class AsymmetryInterpolated:
    """A slab engine for any g in [0, :data:`G_MAX`] from engines tabulated at :data:`G_NODES`.

    Parameters
    ----------
    engines : mapping of float to callable
        ``{g_node: engine}``; each engine maps :class:`LeafParams` (all of that g)
        to :class:`SlabOptics`.
    """

    def __init__(self, engines: Mapping[float, Callable[[LeafParams], SlabOptics]]):
        self.nodes = tuple(sorted(float(g) for g in engines))
        self.engines = {float(g): e for g, e in engines.items()}
        lagrange_weights(self.nodes[0], self.nodes)  # checks the nodes
        self._grids: dict[float, tuple] = {}  # g -> (weight, fine grid) pairs: a fit asks for one g many times

    def __getstate__(self):  # the grids are rebuilt where the engine is unpickled, not shipped to workers
        return {k: v for k, v in self.__dict__.items() if k != "_grids"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._grids = {}

    def __call__(self, params: LeafParams) -> SlabOptics:
        if all(hasattr(e, "fine_of") for e in self.engines.values()):
            return self._from_grids(params)
        out = {name: np.zeros(len(params)) for name in _FIELDS}
        for g in np.unique(params.g):
            sel = np.flatnonzero(params.g == g)
            sub_a, sub_s, sub_d = params.sigma_a[sel], params.sigma_s[sel], params.thickness[sel]
            idx, weights = lagrange_weights(float(g), self.nodes)
            for j, w in zip(idx, weights):
                node = self.nodes[j]
                optics = self.engines[node](LeafParams(sub_a, sub_s, node, sub_d))
                for name in _FIELDS:
                    out[name][sel] += w * getattr(optics, name)
        return SlabOptics(**out)

    def _from_grids(self, params: LeafParams) -> SlabOptics:
        """Tables read on fine grids (``engine.fine_of``): one bilinear read per node, the
        slab's grid position computed once (the same sum as calling each node's engine)."""
        def grids_of(g):
            pairs = self._grids.get(g)
            if pairs is None:
                if len(self._grids) >= _GRID_CACHE_SIZE:
                    self._grids.clear()
                idx, weights = lagrange_weights(g, self.nodes)
                pairs = self._grids[g] = tuple((w, self.engines[self.nodes[j]].fine_of(self.nodes[j]))
                                               for j, w in zip(idx, weights))
            return pairs
        return weighted_lookup(grids_of, params)

    def __repr__(self) -> str:
        return f"AsymmetryInterpolated(g nodes {self.nodes}, {type(next(iter(self.engines.values()))).__name__})"
