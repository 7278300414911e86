"""Every albedo from one set of rendered orders: the spectral invariant of a slab.

In a homogeneous slab of optical thickness tau and phase function p, each
scattering multiplies the radiance by the albedo omega while the transport
between scatterings depends on the extinction alone.  The source of order k of
a slab of albedo omega is therefore exactly ``omega**k`` times that of the
conservative slab (omega = 1) of the same tau and p, and so is every quantity
linear in it: the k-th order's exitant flux is ``omega**k A_k(tau, g)``, with
``A_k`` the conservative slab's.  This is the "spectral invariant" of the
canopy literature (Knyazikhin et al. 1998; recollision probability in
Lewis and Disney 1998, whose ``A rho / (1 - B rho)`` is the one-mode geometric
sum of these orders; and the successive-orders form of Cooper and Smith 1985).

Delta-M (:mod:`harness.render.multiple_scattering`) does not break it, if the
orders are tabulated in the scaled variables: the delta-M problem of
``(tau, omega, g)`` is a slab of ``tau* = tau (1 - omega f)`` and
``omega* = omega (1 - f) / (1 - omega f)`` with the truncated phase function
(``f = g**(2M)``, fixed by g and the stream count), and its orders are
``(omega*)**k A*_k(tau*, g)``, where ``A*_k`` are the orders of the conservative
delta-M slab (omega* = 1, rendered as the physical slab of omega = 1 and
``tau = tau* / (1 - f)``).  Since ``tau*`` depends on omega, the orders are
rendered at a grid of ``tau*`` and read at ``tau*(tau, omega)`` by a cubic
spline in ln tau*; in the physical variables the orders would not factor.

:meth:`OrderTable.build` renders the conservative slabs once per g (one
:func:`harness.render.multiple_scattering.successive_orders` run, ``keep_orders``)
and keeps, per tau* node and detector, the per-order exitant fluxes ``A*_k`` and
the Krylov coordinates of the orders' sources.  :meth:`OrderTable.slab` then
gives any albedo without a render:

* orders rendered: ``sum_k (omega*)**k A*_k(tau*)``;
* tail: the sources of the omega* problem are ``(omega*)**k S_k``, so the
  minimal polynomial extrapolation that the renders of that slab would have
  made (:func:`harness.render.multiple_scattering.extrapolate_orders`, Cabay and
  Jackson 1976) is solved again in the stored Krylov coordinates, with the
  conservative slab's K orders (at least as many as that slab itself needs):
  minimise ``|(V - omega* KV) z - S_1|`` over z, total ``omega* z . A*``.  The
  one-geometric-series tail ``A_K (omega lambda) / (1 - omega lambda)``
  (lambda the decay of the last order) is there for comparison
  (``tail="geometric"``); it misses thick, nearly conservative slabs (README).
* nadir detector: order 1 is POV-Ray's own media with the exact
  Henyey-Greenstein phase function at the physical tau, exactly
  ``omega B_1(tau)`` (POV-Ray's media sampling does not depend on the albedo),
  rendered once at omega = 1; orders 2 and up are the delta-M orders, as in
  :func:`harness.render.forward.forward`.
* hemispherical detector: all orders of the delta-M problem, plus the light
  the delta peak carries, ``exp(-tau*) - exp(-tau)``, as diffuse transmittance.

:func:`hemispherical_nodes` and :func:`tabulated_model` give the node values of
the closed loop's tables (:class:`harness.render.slab_table.RenderedSlabTable`,
:class:`harness.render.tabulated.TabulatedModel`) from order tables with no
further render, and :func:`asymmetry_engine` the free-g slab engine
(:class:`harness.physics.asymmetry_interpolation.AsymmetryInterpolated`) from one
order table per g node.  All fluxes are unitless fractions of the incident flux (nadir:
reflectance and transmittance factors), the unscattered beam ``exp(-tau)`` not
included.

Measured (tests/test_order_table.py, benchmarks/order_table.py, README): the
direct render of an albedo equals ``(omega*)**k A*_k`` order by order to 2e-15
(its transport renders get the same source, normalised to max 1), and its
extrapolated sum is matched to 7e-6 (tau 5, omega 0.9, g 0.5); omega**k times the
conservative slab of the same physical tau misses order 2 by 33% (f 0.43).  With
:data:`ORDER_TABLE_QUALITY`, the 192 nodes of the 16 x 12 hemispherical table at
g 0.5 are within 0.0014 (R) and 0.0006 (T) of adding-doubling (worst at tau 20,
albedo 1), where a one-geometric-series tail leaves 0.018 and 0.044.  The spline
in ln tau*, checked on adding-doubling through the same nodes, adds up to 4e-5
at a table's nodes for g <= 0.9 (tau* within 0.12% of tau) and 3e-4 (R), 9e-4
(T) at g 0.95; between nodes (16 nodes over 0.01-20) up to 6e-4 (R), 3.3e-3 (T).
:meth:`OrderTable.slab` solves one small least-squares problem per tau* node and
distinct albedo (about a millisecond each).

References
----------
S. Cabay and L. W. Jackson (1976), SIAM J. Numer. Anal. 13, 734.
J. K. Cooper and J. A. Smith (1985), Remote Sens. Environ. 17, 51.
Y. Knyazikhin, J. V. Martonchik, R. B. Myneni, D. J. Diner and S. W. Running
(1998), J. Geophys. Res. 103(D24), 32257.
P. Lewis and M. Disney (1998), Proc. 1st Int. Workshop on Multiangular
Measurements and Models, Ispra.
W. J. Wiscombe (1977), J. Atmos. Sci. 34, 1408.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from harness.model.params import MAX_OPTICAL_THICKNESS, LeafParams, ParameterError
from harness.model.result import ReflectanceTransmittance
from harness.progress import NO_PROGRESS, Progress
from harness.physics.phase import delta_m_fraction, delta_m_scaling
from harness.physics.slab_table import table_nodes
from harness.render.cache import RenderCache, default_cache_dir
from harness.render.multiple_scattering import OrdersQuality, successive_orders
from harness.scene.batch import MediaQuality

__all__ = [
    "ORDER_TABLE_QUALITY",
    "OrderTable",
    "TABULATED_ORDERS_QUALITY",
    "build_tabulated_model",
    "hemispherical_nodes",
    "order_sum",
    "asymmetry_engine",
    "scaled_variables",
    "star_nodes",
    "tabulated_model",
]

#: Orders of the conservative slabs: as the forward model's, but up to 200 orders and 200
#: height nodes above tau* 4 (the thick conservative slabs have the slowest modes and sum
#: every order's discretisation error; they are rendered once per g, not once per albedo).
#: At g 0.5, albedo 0.999, hemispherical R was 0.0038 below adding-doubling at tau 20 with
#: 96 nodes, 0.0016 with 200; at tau 7.26 and albedo 1, 0.0036 below with 48 nodes.
ORDER_TABLE_QUALITY = OrdersQuality(max_orders=200, thick_depth_nodes=200, thick_optical_depth=4.0)
#: Orders of :func:`build_tabulated_model`'s conservative slabs: the forward model's
#: discretisation (:class:`OrdersQuality`'s defaults, what a point rendered for real gets), up
#: to 200 orders (a conservative slab's modes decay the slowest).
TABULATED_ORDERS_QUALITY = OrdersQuality(max_orders=200)
_DETECTORS = ("hemispherical", "nadir")
_COLUMNS = {"nadir": (0, 1), "hemispherical": (2, 3)}  # in SuccessiveOrdersResult.order_exits


def _check_detector(detector: str) -> None:
    if detector not in _DETECTORS:
        raise ParameterError(f"detector must be one of {_DETECTORS}, got {detector!r}")


def scaled_variables(tau, omega, f):
    """The delta-M problem's (tau*, omega*) of physical slabs.

    Parameters
    ----------
    tau, omega : array_like
        Optical thickness and single-scattering albedo, unitless.
    f : float
        Forward-peak fraction ``g**(2M)`` (:func:`harness.physics.phase.delta_m_fraction`).

    Returns
    -------
    tau_star, omega_star : ndarray
        ``tau (1 - omega f)``, ``omega (1 - f) / (1 - omega f)``, unitless.

    References
    ----------
    Wiscombe (1977).
    """
    omega_star, tau_star = delta_m_scaling(np.asarray(omega, dtype=float), np.asarray(tau, dtype=float), f)
    return np.asarray(tau_star, dtype=float), np.asarray(omega_star, dtype=float)


def order_sum(krylov: np.ndarray, exits: np.ndarray, omega: float, tail: str = "mpe") -> np.ndarray:
    """All orders of the slab of albedo ``omega`` from its conservative slab's orders.

    Parameters
    ----------
    krylov : ndarray, shape (K + 1, K + 1)
        R factor of the QR decomposition of the conservative slab's weighted
        sources ``[S_1 .. S_{K+1}]`` (``SuccessiveOrdersResult.krylov``).
    exits : ndarray, shape (K, q)
        ``A_k``: the conservative slab's exitant fluxes of orders 1..K (unitless).
    omega : float
        Albedo of the slab wanted (of the delta-M problem: omega*), in [0, 1].
    tail : {"mpe", "geometric"}
        Minimal polynomial extrapolation in the span of the K orders (module
        docstring), or one geometric series from the decay of the last order.

    Returns
    -------
    ndarray, shape (q,)
        The sum over all orders of ``omega**k A_k`` (unitless).

    References
    ----------
    Cabay and Jackson (1976); Lewis and Disney (1998).
    """
    k = exits.shape[0]
    if omega == 0.0 or k == 0:
        return np.zeros(exits.shape[1])
    if tail == "geometric":
        norms = np.linalg.norm(krylov[:, : k + 1], axis=0)
        ratio = np.clip(omega * norms[k] / norms[k - 1], 0.0, 0.999) if norms[k - 1] > 0 else 0.0
        powers = omega ** np.arange(1, k + 1)
        return powers @ exits + powers[-1] * exits[-1] * ratio / (1.0 - ratio)
    if tail != "mpe":
        raise ValueError(f"tail must be 'mpe' or 'geometric', got {tail!r}")
    v = krylov[: k + 1, :k]
    kv = krylov[: k + 1, 1 : k + 1]
    scale = np.abs(v[:, 0]).max()
    if scale == 0:
        return np.zeros(exits.shape[1])
    # the rendered slab's least squares with columns omega**i (S_i - omega S_{i+1}), rescaled by omega**(1-i)
    z = np.linalg.lstsq((v - omega * kv) / scale, v[:, 0] / scale, rcond=1e-6)[0]
    return omega * (z @ exits)


@dataclass(frozen=True)
class OrderTable:
    """The orders of conservative slabs at one g: every albedo at any tau without a render.

    Parameters
    ----------
    g : float
        Henyey-Greenstein asymmetry (unitless).
    detector : {"hemispherical", "nadir"}
        What :meth:`slab` returns (:func:`harness.render.forward.forward`'s detectors).
    f : float
        Delta-M forward fraction of the orders (``g**(2M)``, M the streams of g).
    tau : ndarray, shape (n,)
        Physical optical thicknesses the table answers for, [tau[0], tau[-1]];
        the nadir first order is rendered at these.
    tau_star : ndarray, shape (m,)
        The conservative delta-M slabs' optical thicknesses (:func:`star_nodes`).
    exits : ndarray, shape (m, K, 4)
        ``A*_k``: nadir R, nadir T, hemispherical R, hemispherical diffuse T of
        order k of the conservative delta-M slab at each tau* (zero after its orders).
    krylov : ndarray, shape (m, K + 1, K + 1)
        Their sources' Krylov coordinates (:func:`order_sum`).
    orders : ndarray of int, shape (m,)
        Orders rendered per tau* node.
    truncation : ndarray, shape (m,)
        Last change of the conservative slab's extrapolated sum (its truncation estimate).
    first_order : ndarray, shape (n, 2) or None
        Nadir only: POV-Ray's exact-HG single scattering (R, T factors) of the
        slab of omega = 1 at each ``tau``.
    quality : OrdersQuality
        Discretisation of the orders.
    seconds : float
        Wall time of the build, s.
    renders : int
        POV-Ray renders of the build (cached ones included).
    """

    g: float
    detector: str
    f: float
    tau: np.ndarray
    tau_star: np.ndarray
    exits: np.ndarray = field(repr=False)
    krylov: np.ndarray = field(repr=False)
    orders: np.ndarray
    truncation: np.ndarray
    first_order: np.ndarray | None = field(default=None, repr=False)
    quality: OrdersQuality = ORDER_TABLE_QUALITY
    seconds: float = 0.0
    renders: int = 0

    @classmethod
    def build(
        cls,
        g: float,
        n_tau: int = 16,
        detector: str = "hemispherical",
        *,
        tau: Sequence[float] | None = None,
        quality: OrdersQuality = ORDER_TABLE_QUALITY,
        cache: RenderCache | None = None,
        first_order_media: MediaQuality | None = None,
        **orders_kwargs,
    ) -> "OrderTable":
        """Render the conservative slabs' orders (and, for nadir, their first order).

        Parameters
        ----------
        g : float
            Asymmetry, in [0, 1).
        n_tau : int
            Physical tau nodes, those of :func:`harness.physics.slab_table.table_nodes`
            (ln tau 0.01-20), unless ``tau`` is given.
        detector : {"hemispherical", "nadir"}
        tau : sequence of float, optional
            Ascending physical optical thicknesses instead (the nadir table's
            :data:`harness.render.tabulated.TABLE_TAU`, say).
        quality : OrdersQuality
        cache : RenderCache, optional
            Default :func:`harness.render.cache.default_cache_dir`.
        first_order_media : MediaQuality, optional
            The nadir first order's media sampling (:func:`harness.render.forward.forward`'s
            ``quality``; default its default).
        **orders_kwargs
            To :func:`harness.render.multiple_scattering.successive_orders`
            (workers, timeout_s, progress, backend).
        """
        _check_detector(detector)
        if not (isinstance(g, (int, float)) and np.isfinite(g) and 0.0 <= g < 1.0):
            raise ParameterError(f"g must be a number in [0, 1), got {g!r}")
        tau = np.exp(table_nodes(n_tau, 2)[0]) if tau is None else np.asarray(tau, dtype=float)
        if tau.ndim != 1 or tau.size < 4 or not np.isfinite(tau).all() or tau[0] <= 0 \
                or np.any(np.diff(tau) <= 1e-3 * tau[:-1]):
            raise ParameterError(f"tau nodes must be >= 4 ascending positive numbers, each > 0.1% above the last "
                                 f"(a spline through closer nodes is ill-conditioned), got {tau}")
        cache = cache if cache is not None else RenderCache(default_cache_dir())
        f = delta_m_fraction(g, 2 * (quality.forward_streams if g >= quality.forward_g else quality.streams))
        conservative = star_nodes(tau, f)
        tau_star = delta_m_scaling(1.0, conservative, f)[1]  # omega = 1 is omega* = 1
        start = time.perf_counter()
        result = successive_orders(LeafParams(np.zeros(conservative.size), conservative, float(g)), quality,
                                   cache=cache, keep_orders=True, **orders_kwargs)
        renders = result.renders
        first = None
        if detector == "nadir":
            from harness.render.forward import forward

            # on the orders' backend (its concurrency and scheduler), with their timeout
            shared = {k: orders_kwargs[k] for k in ("backend", "timeout_s") if k in orders_kwargs}
            single = forward(LeafParams(np.zeros(tau.size), tau, float(g)), cache=cache, **shared,
                             **({} if first_order_media is None else {"quality": first_order_media}))
            first = np.stack([single.reflectance, single.transmittance], axis=-1)
            renders += len(single.renders)
        return cls(float(g), detector, f, tau, tau_star, result.order_exits.transpose(1, 0, 2), result.krylov,
                   result.orders, result.truncation, first, quality, time.perf_counter() - start, renders)

    def with_detector(self, detector: str) -> "OrderTable":
        """The same orders read for the other detector (nadir needs the first order rendered)."""
        if detector == "nadir" and self.first_order is None:
            raise ValueError("this table has no rendered first order; build it with detector='nadir'")
        return replace(self, detector=detector)

    def node_sums(self, omega_star: float, tail: str = "mpe") -> np.ndarray:
        """(m, 4) sums over all orders at every tau* node for one albedo omega* (:func:`order_sum`)."""
        return np.stack([order_sum(self.krylov[i, : n + 1, : n + 1], self.exits[i, :n], omega_star, tail)
                         for i, n in enumerate(self.orders)])

    def slab(self, tau, omega, tail: str = "mpe") -> ReflectanceTransmittance:
        """R and T (unscattered beam excluded) of slabs of this g, without rendering.

        Parameters
        ----------
        tau, omega : array_like
            Physical optical thickness in [tau[0], tau[-1]] and albedo in [0, 1]
            (broadcast together).
        tail : {"mpe", "geometric"}
            :func:`order_sum`.

        Returns
        -------
        ReflectanceTransmittance
            The table's detector: hemispherical R and diffuse T (fractions of
            the incident flux), or nadir reflectance and transmittance factors.
        """
        tau, omega = (np.asarray(a, dtype=float) for a in np.broadcast_arrays(tau, omega))
        if not np.isfinite(tau).all() or np.any(tau < self.tau[0] * (1 - 1e-9)) or \
                np.any(tau > self.tau[-1] * (1 + 1e-9)):
            raise ParameterError(f"optical thickness must lie in the table's [{self.tau[0]:g}, {self.tau[-1]:g}]")
        if not np.isfinite(omega).all() or np.any((omega < 0) | (omega > 1)):
            raise ParameterError("albedo must lie in [0, 1]")
        tau_star, omega_star = scaled_variables(tau, omega, self.f)
        columns = _COLUMNS[self.detector]
        out = np.zeros((2,) + tau.shape)
        log_nodes = np.log(self.tau_star)
        for w in np.unique(omega_star):
            sel = omega_star == w
            sums = self.node_sums(float(w), tail)[:, columns]
            if self.detector == "nadir":  # orders 2+ of the delta-M problem
                sums = sums - w * self.exits[:, 0, columns]
            out[:, sel] = CubicSpline(log_nodes, sums, axis=0)(np.log(tau_star[sel])).T
        if self.detector == "nadir":
            # (..., 2) -> (2, ...): R and T first, whatever the shape of tau
            out += omega * np.moveaxis(CubicSpline(np.log(self.tau), self.first_order, axis=0)(np.log(tau)), -1, 0)
        else:
            out[1] += np.exp(-tau_star) - np.exp(-tau)
        return ReflectanceTransmittance(out[0], out[1])


def star_nodes(tau: np.ndarray, f: float) -> np.ndarray:
    """Physical optical thicknesses of the conservative slabs (omega = 1) that give the tau* nodes.

    The tau* nodes are the physical nodes, preceded by nodes at their mean ln spacing
    down to ``tau[0] (1 - f)`` (none where f is below a tenth of a spacing, so that
    for small f they are the physical nodes and a table's nodes need no spline).  A
    conservative slab's ``tau* / (1 - f)`` may not exceed
    :data:`harness.model.params.MAX_OPTICAL_THICKNESS`: above ``20 (1 - f)`` the
    spline in ln tau* extrapolates, by at most ``-ln(1 - f)`` (0.038 at g 0.95), and
    only for albedos below 1, where tau* < tau.
    """
    log = np.log(tau)
    step = (log[-1] - log[0]) / (log.size - 1)  # the mean: a close first pair must not make thousands
    extra = max(0, int(np.ceil(-np.log1p(-f) / step - 0.1)))
    nodes = np.concatenate([log[0] - step * np.arange(extra, 0, -1), log])
    return np.unique(np.minimum(np.exp(nodes) / (1.0 - f), MAX_OPTICAL_THICKNESS))


def hemispherical_nodes(table: OrderTable, n_tau: int = 16, n_albedo: int = 12) -> np.ndarray:
    """Hemispherical R and diffuse T, shape (n_tau, n_albedo, 2), on
    :func:`harness.physics.slab_table.table_nodes`' grid, from an order table."""
    log_tau, u = table_nodes(n_tau, n_albedo)
    tt, uu = np.meshgrid(np.exp(log_tau), u, indexing="ij")
    rt = table.with_detector("hemispherical").slab(tt, 1.0 - uu**2)
    return np.stack([rt.reflectance, rt.transmittance], axis=-1)


def tabulated_model(tables: Sequence[OrderTable], axes=None, detector: str = "nadir", seconds: float | None = None):
    """A :class:`harness.render.tabulated.TabulatedModel` from order tables, one per g node.

    Parameters
    ----------
    tables : sequence of OrderTable
        Tables at the g nodes of ``axes``, each covering its tau nodes (with a rendered
        first order for the nadir detector).
    axes : harness.render.tabulated.TableAxes, optional
        Default: the albedo-by-albedo table's (10 tau x 9 u x 7 g).
    detector : {"nadir", "hemispherical"}
        What the model returns (:func:`harness.render.forward.forward`'s detectors).
    seconds : float, optional
        The model's ``render_seconds`` (default: the sum of the tables' build times).
    """
    from harness.render.tabulated import TableAxes, TabulatedModel

    _check_detector(detector)
    axes = axes or TableAxes()
    by_g = {round(t.g, 9): t for t in tables}
    missing = [g for g in axes.g if round(float(g), 9) not in by_g]
    if missing:
        raise ValueError(f"no order table for g = {missing}")
    shape = axes.shape
    r, t = np.empty(shape), np.empty(shape)
    tt, uu = np.meshgrid(axes.tau, axes.u, indexing="ij")
    for j, g in enumerate(axes.g):
        values = by_g[round(float(g), 9)].with_detector(detector).slab(tt, 1.0 - uu**2)
        r[:, :, j], t[:, :, j] = values.reflectance, values.transmittance
    seconds = sum(table.seconds for table in tables) if seconds is None else seconds
    return TabulatedModel(axes, r, t, "multiple", detector, seconds)


def build_tabulated_model(axes=None, detector: str = "nadir", *, quality: OrdersQuality = TABULATED_ORDERS_QUALITY,
                          first_order_media: MediaQuality | None = None, cache: RenderCache | None = None,
                          workers: int | None = None, scheduler: str | None = None,
                          progress: Progress = NO_PROGRESS):
    """The multiple-scattering :class:`harness.render.tabulated.TabulatedModel` of ``axes``, from one
    :class:`OrderTable` per g node: the conservative slabs of each g are rendered once, and every
    albedo node is read from their orders, so the albedo axis costs no render.

    Parameters
    ----------
    axes : harness.render.tabulated.TableAxes, optional
        Default :data:`harness.render.tabulated.ORDER_AXES` (19 tau x 33 u x 10 g).
    detector : {"nadir", "hemispherical"}
    quality : OrdersQuality
        The orders' discretisation (default :data:`TABULATED_ORDERS_QUALITY`, the forward
        model's but for up to 200 orders instead of 80, so a point rendered for real by
        :func:`harness.render.forward.forward` differs from the table by the table's
        interpolation and by how each sums the orders' tail).
    first_order_media : MediaQuality, optional
        The nadir first order's media sampling (:meth:`OrderTable.build`).
    cache, workers, scheduler
        As :func:`harness.render.forward.forward`; the g nodes are built side by side, two at a
        time per worker.
    progress : Progress
        Counts the g nodes built.

    Returns
    -------
    harness.render.tabulated.TabulatedModel
        ``render_seconds``: the build's wall time.
    """
    from harness.render.backend import get_backend
    from harness.render.tabulated import ORDER_AXES

    _check_detector(detector)
    axes = axes or ORDER_AXES
    start = time.perf_counter()
    progress.start(len(axes.g), "order tables (one per g)")
    with get_backend(scheduler, workers, cluster=False) as backend:
        def one(g: float) -> OrderTable:
            table = OrderTable.build(float(g), detector=detector, tau=axes.tau, quality=quality, cache=cache,
                                     first_order_media=first_order_media, backend=backend)
            progress.advance()
            return table

        pool = ThreadPoolExecutor(max_workers=max(1, 2 * (workers or os.cpu_count() or 1)))
        try:
            tables = list(pool.map(one, axes.g))
        except BaseException:  # a failed or interrupted g: the nodes not started are not built either
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            progress.close()
        pool.shutdown()
    return tabulated_model(tables, axes, detector, seconds=time.perf_counter() - start)


def asymmetry_engine(tables: Sequence[OrderTable], n_albedo: int = 12, quad_pts: int = 32):
    """A slab engine for any g between the tables' g: one
    :class:`harness.render.slab_table.RenderedSlabTable` per hemispherical order table
    (:meth:`~harness.render.slab_table.RenderedSlabTable.from_orders`, no render),
    interpolated in g by :class:`harness.physics.asymmetry_interpolation.AsymmetryInterpolated`
    (at least 4 tables; :data:`harness.physics.asymmetry_interpolation.G_NODES` for the fit's range).
    """
    from harness.physics.asymmetry_interpolation import AsymmetryInterpolated
    from harness.render.slab_table import RenderedSlabTable

    return AsymmetryInterpolated({t.g: RenderedSlabTable.from_orders(t, n_albedo, quad_pts) for t in tables})
