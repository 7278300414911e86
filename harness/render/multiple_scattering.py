"""Multiple scattering by successive orders, each order rendered by POV-Ray.

POV-Ray's media are single-scattering.  For a horizontally homogeneous slab lit
by a normal collimated beam, the radiance of order n depends only on the height
y in the slab and the direction cosine mu.  This module computes all orders:

1. The source of order 1 is the scattered direct beam,
   ``S_1(y, mu) = sigma_s p(mu, -1) / (4 pi) exp(-sigma_t (1 - y))`` (the beam enters
   at the top, y = 1, with unit irradiance).
2. POV-Ray carries a source to radiance: ``ms_transport.pov`` renders, for each
   direction mu_j of a Gauss quadrature and each height node y_k, the source
   integrated along the ray through an emission slab of extinction sigma_t
   (``harness.scene.transport``).  A tile emits the source of one direction only,
   so an isotropic POV-Ray emission gives the exact anisotropic answer.
3. Python applies the phase function (a quadrature over mu'):
   ``S_{n+1}(y, mu_i) = sigma_s / 2 sum_j w_j p(mu_i, mu_j) I_n(y, mu_j)``.
4. Repeat.  The orders decay geometrically; the tail is extrapolated from the
   orders rendered (below).

Approximations, each measured (README, "Multiple scattering"):

* Delta-M (W. J. Wiscombe 1977, J. Atmos. Sci. 34, 1408): the Henyey-Greenstein
  phase function is split into a forward delta of weight ``f = g**(2M)`` and a
  smooth rest of 2M Legendre terms, which an M-point quadrature per hemisphere
  integrates exactly; the delta part goes into the coefficients:
  ``sigma_t* = sigma_t (1 - omega f)``, ``omega* = omega (1 - f) / (1 - omega f)``.
* Nadir detector (HyperBlend's cameras): the first order is POV-Ray's own
  single-scattering media with the exact Henyey-Greenstein phase function
  (``leaf_batch.pov``); orders 2 and up come from the delta-M problem (the TMS
  correction of T. Nakajima and M. Tanaka 1988, JQSRT 40, 51).
* Hemispherical detector (an integrating sphere): the exitant radiance of every
  order on the quadrature directions, cosine weighted; light scattered into the
  delta peak leaves as ``exp(-sigma_t* d) - exp(-sigma_t d)`` of diffuse
  transmittance.
* Depth: sources are piecewise linear between Chebyshev-spaced height nodes
  (POV-Ray's ``density_map`` interpolates linearly).
* Tail: successive orders are a Krylov sequence ``S_{n+1} = K S_n`` of the
  scattering operator K.  One geometric series (the canopy literature's
  ``A rho / (1 - B rho)`` form for high orders) assumes one decay rate; thick,
  nearly conservative slabs have several slow modes, so the sum
  ``(1 - K)^-1 S_1`` is extrapolated within the span of the rendered orders
  (minimal polynomial extrapolation: a least-squares sum of geometric series,
  S. Cabay and L. W. Jackson 1976, SIAM J. Numer. Anal. 13, 734).  Orders are
  rendered until that estimate changes by less than ``tolerance``; the last
  change is reported as the truncation error.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from harness.render.backend import RENDERS_PER_WORKER, Backend, InProcessBackend, map_renders
from harness.render.cache import RenderCache, default_cache_dir
from harness.render.transport import render_transport
from harness.scene.transport import RAY_GAP, TransportBatch
from harness.model.params import LeafParams, ParameterError
from harness.model.result import ReflectanceTransmittance
from harness.physics.phase import delta_m_fraction, delta_m_moments, delta_m_scaling, phase_matrix
from harness.physics.quadrature import hemisphere_quadrature
from harness.scene.batch import CHANNELS, MediaQuality
from harness.progress import NO_PROGRESS, Progress

__all__ = [
    "OrdersQuality",
    "SuccessiveOrdersResult",
    "TILES_PER_RENDER",
    "extrapolate_orders",
    "height_nodes",
    "pack_orders_tiles",
    "successive_orders",
    "update_estimates",
]

_log = logging.getLogger(__name__)

#: Tiles (leaf triples) per transport render: fixed, so that renders and their
#: cache keys do not depend on the number of workers.
TILES_PER_RENDER = 8


@dataclass(frozen=True)
class OrdersQuality:
    """Discretisation of the successive orders (defaults: README error budget).

    streams : quadrature directions per hemisphere (M); the delta-M phase
        function keeps 2M Legendre terms.
    forward_streams, forward_g : slabs with g >= forward_g get forward_streams
        instead: the nadir transmittance looks straight into the forward peak,
        which 16 streams blur (2.2 -> 1.7 of multiple-scattering nadir T at
        tau 1, omega 0.9, g 0.9; 32 streams give 2.16, Cycles 2.19 +- 0.02).
    depth_nodes : height nodes of the piecewise-linear sources.
    thick_depth_nodes, thick_media, thick_optical_depth : slabs with
        sigma_t d above thick_optical_depth get thick_depth_nodes and
        thick_media instead.  Their errors are amplified by the many orders a
        nearly conservative thick slab needs: hemispherical R at tau 20,
        omega 0.999, g 0.5 was 0.0083 low with 96 nodes and 100 intervals x 3
        over 30 mean free paths, 0.0035 low with 200 intervals over 20.
    min_orders, max_orders : orders rendered at least / at most.
    tolerance : stop once the extrapolated R and T (every detector) change by
        less than this (absolute) between checks ``check_every`` orders apart.
    path_limit : a detector ray is cut after this many mean free paths of the
        most transparent leaf on its tile (exp(-20) of the source remains).
    max_channel_ratio : leaves share a tile only if their extinctions differ by
        at most this factor, so each is sampled finely along the cut ray.
    media : POV-Ray sampling along each ray.
    """

    streams: int = 16
    forward_streams: int = 32
    forward_g: float = 0.75
    depth_nodes: int = 48
    thick_depth_nodes: int = 96
    thick_media: MediaQuality = MediaQuality(intervals=200)
    thick_optical_depth: float = 8.0
    min_orders: int = 8
    max_orders: int = 80
    check_every: int = 4
    tolerance: float = 2e-4
    path_limit: float = 20.0
    max_channel_ratio: float = 1.25
    media: MediaQuality = MediaQuality()

    def __post_init__(self):
        for name, low, high in (("streams", 2, 32), ("forward_streams", 2, 32), ("depth_nodes", 4, 200),
                                ("thick_depth_nodes", 4, 200), ("min_orders", 2, 1000),
                                ("max_orders", 2, 1000), ("check_every", 1, 100)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
                raise ParameterError(f"orders {name} must be an integer in [{low}, {high}], got {value!r}")
        if self.min_orders > self.max_orders:
            raise ParameterError("min_orders must not exceed max_orders")
        for name, low in (("tolerance", 0.0), ("path_limit", 1.0), ("max_channel_ratio", 1.0),
                          ("forward_g", -1.0), ("thick_optical_depth", 0.0)):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not np.isfinite(value) or value <= low and name == "tolerance" \
                    or value < low:
                raise ParameterError(f"orders {name} must be a finite number above {low}, got {value!r}")


@dataclass(frozen=True)
class SuccessiveOrdersResult:
    """Multiple-scattering parts of N slabs, and how they converged.

    nadir : orders 2 and up, nadir reflectance and transmittance factors (add the
        exact first order of POV-Ray's media for the total).
    hemispherical : all orders, reflectance and diffuse transmittance (fractions
        of the incident flux; the unscattered beam excluded).
    nadir_first_order : the delta-M first order in the nadir geometry (only to
        measure the first-order correction; not part of ``nadir``).
    orders : orders rendered per slab.
    truncation : last change of the extrapolated values per slab, the
        truncation error estimate (max over R, T and both detectors).
    geometric_tail : the hemispherical R and T if the tail were one geometric
        series from the last two orders (for comparison; not used).
    renders : POV-Ray renders made (cached ones included).
    order_exits : with ``keep_orders``, (orders, N, 4): nadir R, nadir T,
        hemispherical R, hemispherical diffuse T of each order of the delta-M
        problem (the unscattered gain not included), zero after a slab's last order.
    krylov : with ``keep_orders``, (N, orders + 1, orders + 1): per slab the R
        factor of the QR decomposition of its weighted sources ``[S_1 .. S_{n+1}]``
        (n its orders; zero beyond), the coordinates in which the tail's
        least-squares problem is solved (:func:`extrapolate_orders`); with
        ``order_exits`` it redoes the extrapolation for any albedo
        (:mod:`harness.render.order_table`).
    """

    nadir: ReflectanceTransmittance
    hemispherical: ReflectanceTransmittance
    nadir_first_order: ReflectanceTransmittance
    orders: np.ndarray
    truncation: np.ndarray
    geometric_tail: ReflectanceTransmittance
    renders: int
    order_hemispherical: np.ndarray = field(repr=False)  # (orders, N, 2): R and T of each order
    order_exits: np.ndarray | None = field(default=None, repr=False)
    krylov: np.ndarray | None = field(default=None, repr=False)


# --- depth discretisation ------------------------------------------------------------


def height_nodes(count: int) -> np.ndarray:
    """Chebyshev-spaced heights on [0, 1]: dense at both faces, where sources bend most."""
    return 0.5 * (1.0 - np.cos(np.pi * np.arange(count) / (count - 1)))


# --- the driver -------------------------------------------------------------------


@dataclass(frozen=True)
class _Layout:
    """Tiles: leaves packed up to three per tile (equal g, similar extinction)."""

    index: np.ndarray  # (tiles3, 3) leaf per channel or -1
    g: np.ndarray  # (tiles3,)


def pack_orders_tiles(g: np.ndarray, extinction: np.ndarray, max_ratio: float) -> _Layout:
    """Leaves of equal g and extinctions within ``max_ratio`` share a tile."""
    order = np.lexsort((extinction, g))
    rows, tile_g = [], []
    row: list[int] = []
    for leaf in order:
        if row and (g[leaf] != g[row[0]] or len(row) == CHANNELS
                    or extinction[leaf] > max_ratio * max(extinction[row[0]], 1e-12)):
            rows.append(row)
            row = []
        row.append(int(leaf))
    if row:
        rows.append(row)
    index = np.full((len(rows), CHANNELS), -1, dtype=np.int64)
    for t, members in enumerate(rows):
        index[t, : len(members)] = members
        tile_g.append(g[members[0]])
    return _Layout(index, np.array(tile_g, dtype=float))


def successive_orders(
    params: LeafParams,
    quality: OrdersQuality = OrdersQuality(),
    *,
    cache: RenderCache | None = None,
    timeout_s: float = 600.0,
    workers: int | None = None,
    progress: Progress = NO_PROGRESS,
    backend: Backend | None = None,
    keep_orders: bool = False,
) -> SuccessiveOrdersResult:
    """Multiple scattering of N slabs: one POV-Ray render per order for all of them
    (one sequence of renders per discretisation class: forward-peaked, thick; the
    classes iterate side by side).

    workers : with no ``backend``, an in-process backend of
        ``RENDERS_PER_WORKER * workers`` POV-Ray processes at once (default workers:
        the CPUs); results and cache keys do not depend on it.
    progress : counts the slabs whose orders stopped (converged, or ``max_orders``
        reached); each convergence check is logged at DEBUG level.
    backend : an open :class:`harness.render.backend.Backend` (a Dask cluster, say) to render on.
    keep_orders : also return every order's exits and the Krylov coordinates
        (``order_exits``, ``krylov``), not only the extrapolated sums.
    """
    cache = cache if cache is not None else RenderCache(default_cache_dir())
    if backend is None:
        backend = InProcessBackend(RENDERS_PER_WORKER * (workers or os.cpu_count() or 1))
    forward = params.g >= quality.forward_g
    thick = params.optical_thickness > quality.thick_optical_depth
    classes = []
    for is_forward in (False, True):
        for is_thick in (False, True):
            members = np.flatnonzero((forward == is_forward) & (thick == is_thick))
            if members.size:
                streams = quality.forward_streams if is_forward else quality.streams
                nodes = quality.thick_depth_nodes if is_thick else quality.depth_nodes
                media = quality.thick_media if is_thick else quality.media
                classes.append((members, streams, nodes, media))

    def iterate(spec):
        members, streams, nodes, media = spec
        return members, _successive_orders(params[members], streams, nodes, media, quality, cache, timeout_s,
                                           backend, progress, keep_orders)

    progress.start(len(params), "slabs (successive orders)")
    try:
        with ThreadPoolExecutor(max_workers=max(1, len(classes))) as pool:
            results = list(pool.map(iterate, classes))
    finally:
        progress.close()
    return _merge(len(params), results)


def _merge(n: int, results: list[tuple[np.ndarray, SuccessiveOrdersResult]]) -> SuccessiveOrdersResult:
    """One result for all N slabs from results for subsets ``members``."""
    orders = max(r.order_hemispherical.shape[0] for _, r in results)

    def gather(get):
        first = get(results[0][1])
        out = np.full((n,) + first.shape[1:], np.nan)
        for members, r in results:
            out[members] = get(r)
        return out

    def rt(name):
        return ReflectanceTransmittance(
            gather(lambda r: getattr(r, name).reflectance), gather(lambda r: getattr(r, name).transmittance)
        )

    def padded(r):  # (orders, N_sub, 2), zeros after its last order
        extra = orders - r.order_hemispherical.shape[0]
        return np.pad(r.order_hemispherical, ((0, extra), (0, 0), (0, 0))).transpose(1, 0, 2)

    def padded_krylov(r):  # (N_sub, orders + 1, orders + 1), zeros beyond its orders
        extra = orders - r.krylov.shape[1] + 1
        return np.pad(r.krylov, ((0, 0), (0, extra), (0, extra)))

    kept = results[0][1].order_exits is not None
    return SuccessiveOrdersResult(
        nadir=rt("nadir"),
        hemispherical=rt("hemispherical"),
        nadir_first_order=rt("nadir_first_order"),
        orders=gather(lambda r: r.orders).astype(int),
        truncation=gather(lambda r: r.truncation),
        geometric_tail=rt("geometric_tail"),
        renders=sum(r.renders for _, r in results),
        order_hemispherical=gather(padded).transpose(1, 0, 2),
        order_exits=gather(lambda r: np.pad(r.order_exits, ((0, orders - r.order_exits.shape[0]), (0, 0), (0, 0)))
                           .transpose(1, 0, 2)).transpose(1, 0, 2) if kept else None,
        krylov=gather(padded_krylov) if kept else None,
    )


def _successive_orders(
    params: LeafParams,
    streams: int,
    depth_nodes: int,
    media: MediaQuality,
    quality: OrdersQuality,
    cache: RenderCache,
    timeout_s: float,
    backend: Backend,
    progress: Progress,
    keep_orders: bool = False,
) -> SuccessiveOrdersResult:
    """The successive orders of N slabs: ``streams`` per hemisphere, ``depth_nodes`` heights,
    ``media`` sampling along each transport ray."""
    n = len(params)
    mu, w = hemisphere_quadrature(streams)
    m = streams
    quad_mu = np.concatenate([mu, -mu])  # propagation cosines: + up, - down
    out_mu = np.concatenate([quad_mu, [1.0, -1.0]])  # plus the two nadir exits
    heights = height_nodes(depth_nodes)

    tau = params.optical_thickness
    omega = np.divide(params.sigma_s * params.thickness, tau, out=np.zeros(n), where=tau > 0)
    f = np.array([delta_m_fraction(g, 2 * m) for g in params.g])  # 2M Legendre terms
    ext = delta_m_scaling(omega, tau, f)[1]  # sigma_t* per unit thickness
    sca = tau * omega * (1.0 - f)  # sigma_s* per unit thickness

    layout = pack_orders_tiles(params.g, ext, quality.max_channel_ratio)
    tiles = layout.index.shape[0]
    filled = layout.index >= 0
    leaf = np.where(filled, layout.index, 0)
    t_ext = np.where(filled, ext[leaf], 0.0)  # (tiles, 3)
    t_sca = np.where(filled, sca[leaf], 0.0)
    phase = np.empty((tiles, out_mu.size, quad_mu.size))
    beam = np.empty((tiles, out_mu.size))
    for t, g in enumerate(layout.g):
        moments = delta_m_moments(g, 2 * m)[1]
        phase[t] = phase_matrix(moments, out_mu, quad_mu)
        beam[t] = phase_matrix(moments, out_mu, [-1.0])[:, 0]
    wq = np.concatenate([w, w])

    # order 1: the scattered beam, (tiles, dirs, nodes, 3)
    source = (t_sca[:, None, None, :] / (4 * np.pi)) * beam[:, :, None, None] \
        * np.exp(-t_ext[:, None, None, :] * (1.0 - heights)[None, None, :, None])

    exits_per_order = []  # (tiles, 3, 4): nadir R, nadir T, hemispherical R, hemispherical T
    sources = []  # Krylov vectors over (quadrature dirs, nodes), (tiles, 2M*K, 3)
    active = np.ones(tiles, dtype=bool)
    estimate = np.full((tiles, CHANNELS, 4), np.nan)
    geometric = np.full((tiles, CHANNELS, 4), np.nan)
    change = np.full((tiles, CHANNELS), np.inf)
    orders = np.zeros(tiles, dtype=int)
    renders = 0
    node_weight = np.sqrt(wq[:, None] * np.gradient(heights)[None, :]).ravel()
    left = n  # slabs still iterating, as last counted

    for order in range(1, quality.max_orders + 1):
        sources.append(source[:, : 2 * m].reshape(tiles, -1, CHANNELS) * node_weight[None, :, None])
        radiance = _render_order(source, t_ext, out_mu, heights, active, media, quality.path_limit, cache, timeout_s,
                                 backend)
        renders += 1
        orders[active] = order
        exits = np.stack(
            [
                np.pi * radiance[:, 2 * m, -1],
                np.pi * radiance[:, 2 * m + 1, 0],
                2 * np.pi * np.einsum("j,tjc->tc", w * mu, radiance[:, :m, -1]),
                2 * np.pi * np.einsum("j,tjc->tc", w * mu, radiance[:, m : 2 * m, 0]),
            ],
            axis=-1,
        )
        exits_per_order.append(exits)
        source = 0.5 * t_sca[:, None, None, :] * np.einsum(
            "tij,tjkc->tikc", phase * wq[None, None, :], radiance[:, : 2 * m]
        )
        last_order = order == quality.max_orders
        if order >= quality.min_orders and ((order - quality.min_orders) % quality.check_every == 0 or last_order):
            following = source[:, : 2 * m].reshape(tiles, -1, CHANNELS) * node_weight[None, :, None]
            for t in np.flatnonzero(active):
                change[t] = update_estimates(t, estimate, filled, sources, following, exits_per_order)
                ratio = _geometric_ratio(sources[-1][t], following[t])
                geometric[t] = np.sum([e[t] for e in exits_per_order], axis=0) \
                    + exits_per_order[-1][t] * (ratio / (1.0 - ratio))[:, None]
                if (change[t][filled[t]] < quality.tolerance).all():
                    active[t] = False
            iterating = int(filled[active].sum())
            progress.advance(left - iterating)
            left = iterating
            _log.debug("order %d: %d of %d slabs iterating", order, iterating, n)
            if not active.any():
                break
    progress.advance(left)  # those still iterating at max_orders stop here
    change = np.where(np.isfinite(change), change, np.inf)
    first = exits_per_order[0]
    unscattered_gain = np.where(filled, np.exp(-t_ext) - np.exp(-np.where(filled, tau[leaf], 0.0)), 0.0)

    def per_leaf(values):  # (tiles, 3) -> (N,)
        out = np.full(n, np.nan)
        out[layout.index[filled]] = values[filled]
        return out

    order_hem = np.stack([np.stack([per_leaf(e[..., 2]), per_leaf(e[..., 3])], axis=-1) for e in exits_per_order])
    order_exits = krylov = None
    if keep_orders:
        order_exits = np.stack([np.stack([per_leaf(e[..., q]) for q in range(4)], axis=-1) for e in exits_per_order])
        # S_1 .. S_{last+1}: a slab that stopped at order n has S_{n+1} != 0 and zeros after it
        vectors = np.stack(sources + [source[:, : 2 * m].reshape(tiles, -1, CHANNELS) * node_weight[None, :, None]],
                           axis=-1)
        krylov = np.zeros((n, vectors.shape[-1], vectors.shape[-1]))
        for t, c in zip(*np.nonzero(filled)):
            k = orders[t] + 1
            krylov[layout.index[t, c], :k, :k] = np.linalg.qr(vectors[t, :, c, :k], mode="r")
    return SuccessiveOrdersResult(
        nadir=ReflectanceTransmittance(per_leaf(estimate[..., 0] - first[..., 0]),
                                       per_leaf(estimate[..., 1] - first[..., 1])),
        hemispherical=ReflectanceTransmittance(per_leaf(estimate[..., 2]),
                                               per_leaf(estimate[..., 3] + unscattered_gain)),
        nadir_first_order=ReflectanceTransmittance(per_leaf(first[..., 0]), per_leaf(first[..., 1])),
        orders=per_leaf(np.broadcast_to(orders[:, None], filled.shape)).astype(int),
        truncation=per_leaf(change),
        geometric_tail=ReflectanceTransmittance(per_leaf(geometric[..., 2]),
                                                per_leaf(geometric[..., 3] + unscattered_gain)),
        renders=renders,
        order_hemispherical=order_hem,
        order_exits=order_exits,
        krylov=krylov,
    )


def update_estimates(t: int, estimate: np.ndarray, filled: np.ndarray, sources: list[np.ndarray],
                     following: np.ndarray, exits_per_order: list[np.ndarray]) -> np.ndarray:
    """Extrapolate tile ``t``'s sum of all orders again, in place in ``estimate`` (tiles, 3, k),
    for its filled channels; return each channel's largest change (NaN until two checks ran).

    ``sources``: the weighted S_1 .. S_N (tiles, points, 3) so far, ``following`` S_{N+1},
    ``exits_per_order``: the (tiles, 3, k) detector values of orders 1..N.
    """
    previous = estimate[t].copy()
    for c in np.flatnonzero(filled[t]):
        estimate[t, c] = extrapolate_orders([s[t, :, c] for s in sources] + [following[t, :, c]],
                                            np.array([e[t, c] for e in exits_per_order]))
    return np.abs(estimate[t] - previous).max(axis=-1)


def extrapolate_orders(sources: list[np.ndarray], exits: np.ndarray) -> np.ndarray:
    """Sum of all orders from the first N: minimal polynomial extrapolation.

    ``sources`` are S_1 .. S_{N+1} (weighted), ``exits`` the (N, k) detector
    values of orders 1..N.  Finds y minimising |(V - KV) y - S_1| with
    V = [S_1..S_N], KV = [S_2..S_{N+1}]; the total is then sum_i y_i exits_i.
    """
    v = np.stack(sources[:-1], axis=1)
    kv = np.stack(sources[1:], axis=1)
    scale = np.abs(v[:, 0]).max()
    if scale == 0:
        return np.zeros(exits.shape[1])
    y = np.linalg.lstsq((v - kv) / scale, v[:, 0] / scale, rcond=1e-6)[0]
    return y @ exits


def _geometric_ratio(last_source: np.ndarray, following: np.ndarray) -> np.ndarray:
    """Decay rate of the last order, |S_{N+1}| / |S_N| per channel (< 1); arrays (nodes, 3)."""
    last = np.linalg.norm(last_source, axis=0)
    nxt = np.linalg.norm(following, axis=0)
    return np.clip(np.divide(nxt, last, out=np.zeros_like(last), where=last > 0), 0.0, 0.999)


def _render_order(
    source: np.ndarray,
    extinction: np.ndarray,
    out_mu: np.ndarray,
    heights: np.ndarray,
    active: np.ndarray,
    media: MediaQuality,
    path_limit: float,
    cache: RenderCache,
    timeout_s: float,
    backend: Backend,
) -> np.ndarray:
    """Radiance (tiles, dirs, nodes, 3) of one order; zero where no light can arrive.

    Upward radiance at the bottom and downward radiance at the top are zero;
    the nadir directions are needed only where they leave the slab.
    """
    tiles, dirs, nodes, _ = source.shape
    radiance = np.zeros_like(source)
    live = np.flatnonzero(active)
    if live.size == 0:
        return radiance
    # per tile and channel, scale the source to |max| 1 so half floats keep their precision
    scale = np.abs(source[live]).max(axis=2, keepdims=True)
    scale = np.where(scale > 0, scale, 1.0)
    scaled = source[live] / scale
    # one ray per (direction, node) where light can arrive, the same for every tile
    quad_dirs = dirs - 2
    pairs = [
        (d, k)
        for d, mu in enumerate(out_mu)
        for k in (
            (range(1, nodes) if mu > 0 else range(0, nodes - 1))
            if d < quad_dirs
            else ([nodes - 1] if mu > 0 else [0])
        )
    ]
    ray_dir, ray_node = (np.array(column) for column in zip(*pairs))
    mu = out_mu[ray_dir]
    up = mu > 0
    y = heights[ray_node]
    sin = np.sqrt(np.clip(1.0 - mu * mu, 0.0, None))
    lightest = np.where(extinction[live] > 0, extinction[live], np.inf).min(axis=1)
    path = np.where(np.isinf(lightest), 1e4, path_limit / lightest)  # empty tiles: any length
    reach = np.minimum(path[:, None], (np.where(up, y, 1.0 - y) / np.abs(mu))[None, :])  # (live, rays)
    chunks = [slice(i, i + TILES_PER_RENDER) for i in range(0, live.size, TILES_PER_RENDER)]

    def render(chunk: slice) -> np.ndarray:
        tiles_here = live[chunk]
        count = tiles_here.size
        batch = TransportBatch(
            heights=heights,
            extinction=np.repeat(extinction[tiles_here], dirs, axis=0),
            source=scaled[chunk].reshape(count * dirs, nodes, 3),
            ray_tile=(np.arange(count)[:, None] * dirs + ray_dir[None, :]).ravel(),
            ray_bottom=np.tile(np.where(up, 0.0, y), count),
            ray_top=np.tile(np.where(up, y, 1.0), count),
            ray_half_width=np.minimum(reach[chunk] * sin[None, :] + 1e-3, 1e5).ravel(),
            ray_origin=np.tile(np.stack([0 * y, np.where(up, y + RAY_GAP, y - RAY_GAP), 0 * y], axis=1), (count, 1)),
            ray_direction=np.tile(np.stack([sin, -mu, 0 * mu], axis=1), (count, 1)),
        )
        return render_transport(batch, media, cache, timeout_s).reshape(count, ray_dir.size, 3)

    labels = [f"transport render of tiles {c.start}-{min(c.stop, live.size) - 1} of {live.size}" for c in chunks]
    seen = np.concatenate(map_renders(backend, render, chunks, labels=labels))
    radiance[live[:, None], ray_dir[None, :], ray_node[None, :]] = seen * scale[:, ray_dir, 0]
    return radiance
