"""POV-Ray's multiple scattering as slab engines of the closed loop.

* :class:`RenderedSlabTable` -- ``python -m harness loop``'s default engine: the
  collimated fluxes of 16 x 12 slabs at one g rendered once with the successive
  orders and an integrating sphere's detector, then read like the
  adding-doubling table (:mod:`harness.physics.slab_table`).
* :class:`PovraySlabModel` -- POV-Ray renders slab by slab (0.5-3 s each): for
  verifying a fitted leaf at a handful of wavelengths, never inside a fit.

POV-Ray's scene has only a normal sun, so the diffuse-incidence fluxes, which the
interfaces and the two-layer adding formulas need (:mod:`harness.physics.plate`),
come from adding-doubling in both.  All fluxes are unitless fractions of the
incident flux (:class:`SlabOptics`).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from harness.model.params import LeafParams
from harness.model.result import SlabOptics
from harness.physics.adding_doubling import index_matched_fluxes
from harness.physics.slab_table import AddingDoublingTable, lookup, sample_fine, table_nodes
from harness.render.forward import forward
from harness.render.tabulated import rendered_values

__all__ = ["PovraySlabModel", "RenderedSlabTable"]


@dataclass
class PovraySlabModel:
    """POV-Ray multiple scattering (hemispherical detector) as a slab engine.

    Collimated fluxes from ``harness.render.forward.forward(params,
    scattering="multiple", detector="hemispherical", **forward_kwargs)`` (diffuse
    T; the unscattered beam exp(-tau) is added here, as a sphere sees it);
    diffuse-incidence fluxes from ``diffuse_engine``.

    Parameters
    ----------
    diffuse_engine : callable
        Slab engine for the diffuse-incidence fluxes.
    forward_kwargs : mapping
        Passed to :func:`harness.render.forward.forward` (cache, workers, scheduler).
    calls, seconds : int, float
        Renders made and their wall time (s), counted by the calls.
    """

    diffuse_engine: Callable[[LeafParams], SlabOptics] = field(default_factory=AddingDoublingTable)
    forward_kwargs: Mapping = field(default_factory=dict)
    calls: int = 0
    seconds: float = 0.0

    def __call__(self, params: LeafParams) -> SlabOptics:
        start = time.perf_counter()
        result = forward(params, scattering="multiple", detector="hemispherical", **dict(self.forward_kwargs))
        self.seconds += time.perf_counter() - start
        self.calls += 1
        diffuse = self.diffuse_engine(params)
        direct = np.exp(-params.optical_thickness)
        return SlabOptics(result.reflectance, result.transmittance + direct, direct,
                          diffuse.diffuse_reflectance, diffuse.diffuse_transmittance)


@functools.lru_cache(maxsize=16)  # every g node of harness.physics.asymmetry_interpolation
def _rendered_fine(shape: tuple[int, int], nodes: bytes) -> np.ndarray:
    """The fine grid of a rendered table's node values (float64 bytes of ``shape`` + (4,)),
    sampled once per process however many pickled copies of the table a process gets."""
    log_tau, u = table_nodes(*shape)
    return sample_fine(log_tau, u, np.frombuffer(nodes).reshape(*shape, 4))


class RenderedSlabTable:
    """POV-Ray multiple scattering at one g, tabulated: the closed loop's POV-Ray engine.

    The collimated fluxes (R, diffuse T: an integrating sphere's, ``forward(...,
    scattering="multiple", detector="hemispherical")``) of ``n_tau`` x ``n_albedo``
    slabs on the grid of :class:`AddingDoublingTable` (ln tau 0.01-20 x sqrt(1 -
    albedo)) are rendered once; bicubic splines through them, sampled on the
    fine grid and read bilinearly, give any slab at that g in microseconds.
    The diffuse-incidence fluxes are adding-doubling's at the same nodes.  The
    renders are cached like any other; the object pickles with its node values
    only (for Dask workers).

    Parameters
    ----------
    g : float
        The asymmetry parameter of every slab it answers for.
    nodes : ndarray, shape (n_tau, n_albedo, 4)
        [R, diffuse T] for normal and [R, T] for diffuse incidence on
        :func:`harness.physics.slab_table.table_nodes`' grid (unitless).
    seconds : float
        Wall time of the build (renders, or cache reads), s.
    """

    def __init__(self, g: float, nodes: np.ndarray, seconds: float = 0.0):
        self.g = float(g)
        self.nodes = np.ascontiguousarray(nodes, dtype=float)
        if self.nodes.ndim != 3 or self.nodes.shape[2] != 4:
            raise ValueError(f"nodes must be (n_tau, n_albedo, 4), got {self.nodes.shape}")
        self.seconds = seconds

    @classmethod
    def build(cls, g: float = 0.5, n_tau: int = 16, n_albedo: int = 12, quad_pts: int = 32,
              **forward_kwargs) -> "RenderedSlabTable":
        """Render the nodes (kwargs to :func:`harness.render.forward.forward`: cache, workers, scheduler)."""
        log_tau, u = table_nodes(n_tau, n_albedo)
        tt, uu = (a.ravel() for a in np.meshgrid(np.exp(log_tau), u, indexing="ij"))
        albedo = 1.0 - uu**2
        start = time.perf_counter()
        rendered = rendered_values(LeafParams(tt * (1.0 - albedo), tt * albedo, g), "multiple", "hemispherical",
                                   **forward_kwargs)
        seconds = time.perf_counter() - start
        diffuse = index_matched_fluxes(float(g), tt, albedo, quad_pts)
        nodes = np.stack([rendered.reflectance, rendered.transmittance, diffuse[:, 2], diffuse[:, 3]], axis=-1)
        return cls(g, nodes.reshape(n_tau, n_albedo, 4), seconds)

    @classmethod
    def from_orders(cls, orders, n_albedo: int = 12, quad_pts: int = 32) -> "RenderedSlabTable":
        """The same table from a :class:`harness.render.order_table.OrderTable` of g, with no render:
        every albedo from the conservative slabs' orders (the tau nodes are the order table's,
        which must be :func:`harness.physics.slab_table.table_nodes`' of some n_tau)."""
        from harness.render.order_table import hemispherical_nodes

        n_tau = orders.tau.size
        if not np.allclose(orders.tau, np.exp(table_nodes(n_tau, n_albedo)[0]), rtol=1e-9):
            raise ValueError("the order table's tau nodes are not table_nodes' (build it with n_tau, not tau)")
        log_tau, u = table_nodes(n_tau, n_albedo)
        tt, uu = (a.ravel() for a in np.meshgrid(np.exp(log_tau), u, indexing="ij"))
        albedo = 1.0 - uu**2
        rendered = hemispherical_nodes(orders, n_tau, n_albedo).reshape(-1, 2)
        diffuse = index_matched_fluxes(float(orders.g), tt, albedo, quad_pts)
        nodes = np.stack([rendered[:, 0], rendered[:, 1], diffuse[:, 2], diffuse[:, 3]], axis=-1)
        return cls(orders.g, nodes.reshape(n_tau, n_albedo, 4), orders.seconds)

    def fine_of(self, g: float) -> np.ndarray:
        """The fine grid (:func:`harness.physics.slab_table.sample_fine`) of the rendered nodes;
        ``g`` must be the table's own."""
        if g != self.g:
            raise ValueError(f"this rendered table is for g = {self.g:g}; got g = {g:g}")
        return _rendered_fine(self.nodes.shape[:2], self.nodes.tobytes())

    def __call__(self, params: LeafParams) -> SlabOptics:
        if np.any(params.g != self.g):
            raise ValueError(f"this rendered table is for g = {self.g:g}; got g in {np.unique(params.g)}")
        return lookup(self.fine_of, params)

    def __repr__(self) -> str:
        return f"RenderedSlabTable(g={self.g:g}, nodes={self.nodes.shape[0]}x{self.nodes.shape[1]})"
