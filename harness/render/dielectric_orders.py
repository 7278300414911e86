"""Multiple scattering in a slab with dielectric faces: every order through POV-Ray's faces.

A leaf's faces are a refractive-index step against air.  Here the slab's two faces
are geometry in POV-Ray's transport scene (``povscenes/dielectric/``): an
``interior { ior n }`` with Fresnel reflection for unpolarised light and
``conserve_energy``, so POV-Ray refracts every detector ray at a face, reflects
part of it back inside and totally reflects it beyond the critical angle, and the
light reflected inside the leaf reaches the next order of scattering by itself.
The scheme is that of :mod:`harness.render.multiple_scattering` (successive
orders, delta-M, piecewise-linear sources in depth, minimal polynomial
extrapolation of the tail); what differs:

* Directions (:func:`harness.physics.quadrature.dielectric_hemisphere_quadrature`):
  Gauss in the trapped cone and the refraction of an outside Gauss rule in the
  escape cone, so that the jump of the radiance at the critical angle falls
  between the two rules.  The phase matrix of the 2M delta-M Legendre terms is
  renormalised on them (the split rules do not integrate degree 2M - 1 exactly).
* Rays: each (tile, direction) ray runs back along its light through every
  reflection at the faces, and the scene lays the two sources it meets (its own
  direction and the mirrored one) along x on alternate legs.  Inside rays start in
  a cavity of radius :data:`harness.scene.dielectric_transport.CAVITY_RADIUS`;
  the depth nodes therefore stay ``2 x`` that from the faces, and POV-Ray's
  density map holds the source constant over the last 1e-3 of thickness.
* Exits: rays from air through each face, at the outside Gauss nodes.  POV-Ray
  carries the Fresnel transmittance across the face but not the radiance's
  1/n**2 (the solid angle widens on the way out); the flux applies it.
* The sun's beam (normal incidence, unit irradiance): enters with the normal
  Fresnel transmittance and is reflected back and forth between the faces; its
  first-order source is written in closed form, since POV-Ray's shadow rays are
  not refracted and do not reflect (at normal incidence the closed form is exact).
  Light that delta-M keeps in the forward peak stays in that beam, so the
  collimated reflectance and transmittance use the scaled extinction.

All fluxes are fractions of the incident flux (unitless).

References
----------
W. J. Wiscombe (1977), J. Atmos. Sci. 34, 1408 (delta-M).
S. A. Prahl (1995), "The adding-doubling method", in Optical-Thermal Response of
Laser-Irradiated Tissue, Plenum, 101-129 (Fresnel boundaries, the split quadrature).
M. Born and E. Wolf (1999), Principles of Optics, 7th ed., section 1.5 (Fresnel, radiance
across an interface).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from harness.model.params import LeafParams, ParameterError
from harness.physics.dielectric_slab import unscattered_transmittance
from harness.physics.phase import delta_m_fraction, delta_m_moments, delta_m_scaling, phase_matrix
from harness.physics.plate import normal_fresnel_reflectance
from harness.physics.quadrature import DielectricQuadrature, dielectric_hemisphere_quadrature
from harness.render.backend import RENDERS_PER_WORKER, Backend, InProcessBackend, map_renders
from harness.render.cache import RenderCache, default_cache_dir
from harness.render.multiple_scattering import (
    TILES_PER_RENDER,
    OrdersQuality,
    height_nodes,
    pack_orders_tiles,
    update_estimates,
)
from harness.render.transport import render_dielectric_transport
from harness.scene.batch import CHANNELS, MediaQuality
from harness.scene.dielectric_transport import CAVITY_RADIUS, DielectricTransportBatch

__all__ = [
    "FACE_CLEARANCE",
    "INDEX_RANGE",
    "OUTSIDE_GAP",
    "DielectricOrdersResult",
    "dielectric_successive_orders",
    "interior_heights",
    "layer_heights",
]

#: Refractive indices accepted (relative to the air outside, unitless).
INDEX_RANGE = (1.0, 2.0)
#: Height of the first and last depth node above its face (slab thickness 1): the cavity fits.
FACE_CLEARANCE = 2 * CAVITY_RADIUS
#: Distance in air from which an exit ray starts towards its face (scene units): beyond
#: POV-Ray's 1e-4 or so of skipped surfaces.
OUTSIDE_GAP = 1e-3


@dataclass(frozen=True)
class DielectricOrdersResult:
    """R and T of N slabs with dielectric faces for a normal collimated beam (unitless).

    reflectance : all light leaving the lit face, the specular reflection included.
    transmittance : all light leaving the far face, the unscattered beam included.
    unscattered_transmittance : the unscattered beam alone (both faces, every
        internal reflection of it).
    collimated_reflectance : the specular part of ``reflectance`` (the beam and its
        reflections between the faces, with delta-M's forward peak).
    orders : orders rendered per slab.
    truncation : last change of the extrapolated R and T per slab.
    renders : POV-Ray renders made (cached ones included).
    """

    reflectance: np.ndarray
    transmittance: np.ndarray
    unscattered_transmittance: np.ndarray
    collimated_reflectance: np.ndarray
    orders: np.ndarray
    truncation: np.ndarray
    renders: int


def interior_heights(count: int) -> np.ndarray:
    """Chebyshev-spaced depth nodes kept :data:`FACE_CLEARANCE` from both faces (unitless)."""
    return FACE_CLEARANCE + (1.0 - 2.0 * FACE_CLEARANCE) * height_nodes(count)


def dielectric_successive_orders(
    params: LeafParams,
    index,
    quality: OrdersQuality = OrdersQuality(),
    *,
    lower_layer: LeafParams | None = None,
    cache: RenderCache | None = None,
    timeout_s: float = 600.0,
    workers: int | None = None,
    backend: Backend | None = None,
) -> DielectricOrdersResult:
    """Hemispherical R and T of N slabs whose faces have refractive index ``index``.

    Parameters
    ----------
    params : LeafParams
        The slabs (absorption and scattering coefficients, thickness, g).
        With ``lower_layer``, the upper layer of each leaf.
    index : float or array_like, shape (N,)
        Refractive index of each slab relative to the air on both sides, in
        :data:`INDEX_RANGE`; 1 is an index-matched slab.
    quality : OrdersQuality
        ``streams`` (``forward_streams`` for g >= ``forward_g``) directions per
        hemisphere, split evenly between the escape and the trapped cone (all in
        the escape cone for n = 1);
        ``depth_nodes`` and ``media`` (``thick_*`` beyond ``thick_optical_depth``);
        orders, tolerance and ``path_limit`` as for the index-matched slab.
    lower_layer : LeafParams, optional
        A second layer under each slab, of the same g: the leaf is then the two
        layers stacked with no index step between them (each drawn over half the
        thickness; only optical depths matter), POV-Ray carrying the light across
        the interface with its angular distribution.
    cache, timeout_s, workers, backend
        As :func:`harness.render.multiple_scattering.successive_orders`.

    Returns
    -------
    DielectricOrdersResult

    Raises
    ------
    harness.model.params.ParameterError
        If an index is not a finite number in :data:`INDEX_RANGE`, or its shape does
        not match ``params``; if ``lower_layer`` has another length or g.
    """
    n_slabs = len(params)
    index = np.asarray(index, dtype=float)
    if index.ndim == 0:
        index = np.full(n_slabs, float(index))
    if index.shape != (n_slabs,):
        raise ParameterError(f"need one refractive index per slab ({n_slabs}), got shape {index.shape}")
    if not (np.isfinite(index).all() and ((index >= INDEX_RANGE[0]) & (index <= INDEX_RANGE[1])).all()):
        raise ParameterError(f"refractive indices must lie in [{INDEX_RANGE[0]}, {INDEX_RANGE[1]}]")
    if lower_layer is not None and (len(lower_layer) != n_slabs or not np.array_equal(lower_layer.g, params.g)):
        raise ParameterError("the lower layer needs one slab per upper slab, with the same g")
    cache = cache if cache is not None else RenderCache(default_cache_dir())
    if backend is None:
        backend = InProcessBackend(RENDERS_PER_WORKER * (workers or os.cpu_count() or 1))
    out = {name: np.full(n_slabs, np.nan) for name in
           ("reflectance", "transmittance", "unscattered_transmittance", "collimated_reflectance", "truncation")}
    orders = np.zeros(n_slabs, dtype=int)
    renders = 0
    total_tau = params.optical_thickness + (0.0 if lower_layer is None else lower_layer.optical_thickness)
    thick = total_tau > quality.thick_optical_depth
    keys = np.stack([params.g, index, thick], axis=1)

    def iterate(key):
        members = np.flatnonzero((keys == key).all(axis=1))
        g, n, is_thick = float(key[0]), float(key[1]), bool(key[2])
        streams = quality.forward_streams if g >= quality.forward_g else quality.streams
        nodes = quality.thick_depth_nodes if is_thick else quality.depth_nodes
        media = quality.thick_media if is_thick else quality.media
        layers = [params[members]] + ([] if lower_layer is None else [lower_layer[members]])
        return members, _orders_of_group(layers, n, streams, nodes, media, quality, cache, timeout_s, backend)

    # the groups (each face index its own: a tile's three leaves share one POV-Ray interior)
    # iterate side by side, their renders on the one backend
    groups = np.unique(keys, axis=0)
    with ThreadPoolExecutor(max_workers=max(1, min(len(groups), workers or os.cpu_count() or 1))) as pool:
        done = list(pool.map(iterate, groups))
    for members, group in done:
        for name in out:
            out[name][members] = group[name]
        orders[members] = group["orders"]
        renders += group["renders"]
    return DielectricOrdersResult(orders=orders, renders=renders, **out)


def layer_heights(count: int, layers: int) -> tuple[np.ndarray, np.ndarray]:
    """Depth nodes of a slab of ``layers`` equal-height layers, and the layer of each (0 = top).

    Each layer gets ``count // layers`` Chebyshev-spaced nodes; an interface is a height
    given twice (the node below it and the node above it), so that the sources may jump.
    """
    if layers == 1:
        return interior_heights(count), np.zeros(count, dtype=int)
    per_layer = count // layers
    edges = np.linspace(0.0, 1.0, layers + 1)
    edges[0], edges[-1] = FACE_CLEARANCE, 1.0 - FACE_CLEARANCE
    heights = np.concatenate([lo + (hi - lo) * height_nodes(per_layer) for lo, hi in zip(edges[:-1], edges[1:])])
    return heights, np.repeat(np.arange(layers)[::-1], per_layer)


def _orders_of_group(
    layers: list[LeafParams],
    n: float,
    streams: int,
    depth_nodes: int,
    media: MediaQuality,
    quality: OrdersQuality,
    cache: RenderCache,
    timeout_s: float,
    backend: Backend,
) -> dict:
    """The successive orders of slabs (one or two layers each, top first) that share g, the
    face index and the discretisation."""
    n_slabs = len(layers[0])
    escaping = streams if n == 1.0 else streams - streams // 2  # n = 1 traps nothing
    quad = dielectric_hemisphere_quadrature(escaping, max(streams - escaping, 1), n)
    m = quad.mu.size
    dirs_mu = np.concatenate([quad.mu, -quad.mu])  # propagation cosines: + up, - down
    wq = np.concatenate([quad.weight, quad.weight])
    heights, node_layer = layer_heights(depth_nodes, len(layers))

    g = float(layers[0].g[0])
    f = delta_m_fraction(g, 2 * m)
    # per layer, per unit height of the scene (a layer spans 1 / len(layers) of it): delta-M's
    # sigma_t* and sigma_s*, and the true optical depth
    ext_l, sca_l, tau_l = [], [], []
    for layer in layers:
        tau = layer.optical_thickness
        omega = np.divide(layer.sigma_s * layer.thickness, tau, out=np.zeros(n_slabs), where=tau > 0)
        ext_l.append(len(layers) * delta_m_scaling(omega, tau, f)[1])
        sca_l.append(len(layers) * tau * omega * (1.0 - f))
        tau_l.append(tau)
    ext_nodes = np.stack(ext_l)[node_layer].T  # (N, K)
    sca_nodes = np.stack(sca_l)[node_layer].T
    moments = delta_m_moments(g, 2 * m)[1]
    phase = phase_matrix(moments, dirs_mu, dirs_mu)
    phase *= 2.0 / (phase @ wq)[:, None]  # (1/2) sum_j w_j p(mu_i, mu_j) = 1 on the split rule
    beam_phase = phase_matrix(moments, dirs_mu, [-1.0, 1.0])  # from the down and the up beam

    total_ext = np.sum(ext_l, axis=0) / len(layers)  # tau* of the whole leaf
    layout = pack_orders_tiles(layers[0].g, total_ext, quality.max_channel_ratio)
    tiles = layout.index.shape[0]
    filled = layout.index >= 0
    leaf = np.where(filled, layout.index, 0)
    t_ext = np.where(filled[:, None, :], ext_nodes[leaf].transpose(0, 2, 1), 0.0)  # (tiles, K, 3)
    t_sca = np.where(filled[:, None, :], sca_nodes[leaf].transpose(0, 2, 1), 0.0)
    t_tau = np.where(filled, np.sum(tau_l, axis=0)[leaf], 0.0)  # (tiles, 3)

    # the sun's beam inside, its reflections between the faces summed (delta-M extinction)
    below = _depth_below(heights, t_ext)  # (tiles, K, 3) tau* under each node
    t_total = below[:, -1] + t_ext[:, -1] * (1.0 - heights[-1])
    r0 = float(normal_fresnel_reflectance(n))
    e_star = np.exp(-t_total)
    bounce = 1.0 / (1.0 - r0**2 * e_star**2)
    down = (1.0 - r0) * bounce[:, None, :] * np.exp(-(t_total[:, None, :] - below))
    up = (1.0 - r0) * r0 * (e_star * bounce)[:, None, :] * np.exp(-below)
    source = (t_sca[:, None] / (4 * np.pi)) * (
        beam_phase[None, :, 0, None, None] * down[:, None] + beam_phase[None, :, 1, None, None] * up[:, None]
    )  # (tiles, dirs, nodes, 3)

    node_weight = np.sqrt(wq[:, None] * np.gradient(heights)[None, :]).ravel()
    sources, exits_per_order = [], []
    active = np.ones(tiles, dtype=bool)
    estimate = np.full((tiles, CHANNELS, 2), np.nan)
    change = np.full((tiles, CHANNELS), np.inf)
    orders = np.zeros(tiles, dtype=int)
    renders = 0
    outside_flux = 2 * np.pi * quad.outside_weight * quad.outside / n**2  # per exit ray
    for order in range(1, quality.max_orders + 1):
        sources.append(source.reshape(tiles, -1, CHANNELS) * node_weight[None, :, None])
        inside, top, bottom = _render_order(source, t_ext, quad, n, heights, active, media, quality.path_limit,
                                            cache, timeout_s, backend)
        renders += 1
        orders[active] = order
        exits_per_order.append(np.stack([np.einsum("e,tec->tc", outside_flux, top),
                                         np.einsum("e,tec->tc", outside_flux, bottom)], axis=-1))
        source = 0.5 * t_sca[:, None] * np.einsum("ij,tjkc->tikc", phase * wq[None, :], inside)
        last_order = order == quality.max_orders
        if order >= quality.min_orders and ((order - quality.min_orders) % quality.check_every == 0 or last_order):
            following = source.reshape(tiles, -1, CHANNELS) * node_weight[None, :, None]
            for t in np.flatnonzero(active):
                change[t] = update_estimates(t, estimate, filled, sources, following, exits_per_order)
                if (change[t][filled[t]] < quality.tolerance).all():
                    active[t] = False
            if not active.any():
                break

    collimated_t = unscattered_transmittance(t_total, n)  # (tiles, 3), delta-M's forward peak in it
    collimated_r = r0 + r0 * e_star * collimated_t  # the face's own, and the beam back from the far face
    unscattered = unscattered_transmittance(t_tau, n)

    def per_leaf(values):  # (tiles, 3) -> (N,)
        result = np.full(n_slabs, np.nan)
        result[layout.index[filled]] = values[filled]
        return result

    return {
        "reflectance": per_leaf(estimate[..., 0] + collimated_r),
        "transmittance": per_leaf(estimate[..., 1] + collimated_t),
        "unscattered_transmittance": per_leaf(unscattered),
        "collimated_reflectance": per_leaf(collimated_r),
        "truncation": per_leaf(np.where(np.isfinite(change), change, np.inf)),
        "orders": per_leaf(np.broadcast_to(orders[:, None], filled.shape)).astype(int),
        "renders": renders,
    }


def _depth_below(heights: np.ndarray, extinction: np.ndarray) -> np.ndarray:
    """Optical depth from the bottom face up to each node, (tiles, K, 3), for an extinction
    (tiles, K, 3) linear between nodes, a step at a repeated height, constant next to the faces."""
    steps = 0.5 * (extinction[:, 1:] + extinction[:, :-1]) * np.diff(heights)[None, :, None]
    start = extinction[:, :1] * heights[0]
    return np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1)


def _render_order(
    source: np.ndarray,
    extinction: np.ndarray,
    quad: DielectricQuadrature,
    n: float,
    heights: np.ndarray,
    active: np.ndarray,
    media: MediaQuality,
    path_limit: float,
    cache: RenderCache,
    timeout_s: float,
    backend: Backend,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One order's radiance: inside (tiles, dirs, nodes, 3), and what POV-Ray carries out
    through the top and the bottom face at the outside nodes (tiles, escaping, 3).
    ``extinction`` is (tiles, nodes, 3)."""
    tiles, dirs, nodes, _ = source.shape
    m = dirs // 2
    inside = np.zeros_like(source)
    n_out = quad.outside.size
    top = np.zeros((tiles, n_out, CHANNELS))
    bottom = np.zeros_like(top)
    live = np.flatnonzero(active)
    if live.size == 0:
        return inside, top, bottom
    mirror = (np.arange(dirs) + m) % dirs
    # half floats: per tile, direction pair and channel, the sources scaled to |max| 1
    scale = np.maximum(np.abs(source[live]).max(axis=2), np.abs(source[live][:, mirror]).max(axis=2))
    scale = np.where(scale > 0, scale, 1.0)  # (live, dirs, 3)
    odd = source[live] / scale[:, :, None, :]
    even = source[live][:, mirror] / scale[:, :, None, :]

    dirs_mu = np.concatenate([quad.mu, -quad.mu])
    sin = np.sqrt(1.0 - dirs_mu**2)
    tan = sin / np.abs(dirs_mu)
    # the rays of one tile: every (direction, node) inside, then the exits of the escaping directions
    ray_dir = np.repeat(np.arange(dirs), nodes)
    ray_node = np.tile(np.arange(nodes), dirs)
    escaping = np.flatnonzero(quad.escaping)  # indices into the upward half; these match quad.outside
    exit_dir = np.concatenate([escaping, escaping + m])  # up through the top, down through the bottom
    mu_d = dirs_mu[ray_dir]
    y = heights[ray_node]
    camera = np.stack([sin[ray_dir], -mu_d, 0 * mu_d], axis=1)  # runs back along the light
    first_leg = np.where(mu_d > 0, y, 1.0 - y)  # height to the face the ray meets first
    node_x = (2.0 - first_leg) * tan[ray_dir]  # so that the first leg ends at x = 2 tan, an odd leg
    inside_origin = np.stack([node_x, y, 0 * y], axis=1) - CAVITY_RADIUS * camera
    mu_out = np.tile(quad.outside, 2)
    sin_out = np.sqrt(1.0 - mu_out**2)
    up_exit = np.arange(exit_dir.size) < escaping.size
    exit_camera = np.stack([sin_out, np.where(up_exit, -mu_out, mu_out), 0 * mu_out], axis=1)
    exit_origin = np.stack([tan[exit_dir] - OUTSIDE_GAP * sin_out / mu_out,
                            np.where(up_exit, 1.0 + OUTSIDE_GAP, -OUTSIDE_GAP), 0 * mu_out], axis=1)
    all_dir = np.concatenate([ray_dir, exit_dir])
    start_x = np.concatenate([node_x, tan[exit_dir]])  # where each ray's path in the slab begins
    lightest = np.where(extinction[live] > 0, extinction[live], np.inf).min(axis=(1, 2))
    reach = np.minimum(np.where(np.isinf(lightest), 1e4, path_limit / lightest), 1e5)  # path length, per tile
    chunks = [slice(i, i + TILES_PER_RENDER) for i in range(0, live.size, TILES_PER_RENDER)]

    def render(chunk: slice) -> np.ndarray:
        tiles_here = live[chunk]
        count = tiles_here.size
        # the copy ends (black) after path_limit mean free paths: on a grazing first leg too, so that
        # POV-Ray's intervals along it stay a fraction of a mean free path
        x_max = start_x[None, :] + reach[chunk, None] * sin[all_dir][None, :] + 1e-3
        batch = DielectricTransportBatch(
            face_index=n,
            heights=heights,
            extinction=np.repeat(extinction[tiles_here], dirs, axis=0),
            leg_width=np.tile(tan, count),
            source_odd=odd[chunk].reshape(count * dirs, nodes, CHANNELS),
            source_even=even[chunk].reshape(count * dirs, nodes, CHANNELS),
            ray_tile=(np.arange(count)[:, None] * dirs + all_dir[None, :]).ravel(),
            ray_inside=np.tile(np.concatenate([np.ones(ray_dir.size, bool), np.zeros(exit_dir.size, bool)]), count),
            ray_x_min=np.tile(0.5 * tan[all_dir], count),
            ray_x_max=x_max.ravel(),
            ray_origin=np.tile(np.concatenate([inside_origin, exit_origin]), (count, 1)),
            ray_direction=np.tile(np.concatenate([camera, exit_camera]), (count, 1)),
        )
        return render_dielectric_transport(batch, media, cache, timeout_s).reshape(count, all_dir.size, CHANNELS)

    labels = [f"dielectric transport render of tiles {c.start}-{min(c.stop, live.size) - 1} of {live.size}"
              for c in chunks]
    seen = np.concatenate(map_renders(backend, render, chunks, labels=labels)) * scale[:, all_dir]
    inside[live[:, None], ray_dir[None, :], ray_node[None, :]] = seen[:, : ray_dir.size]
    top[live] = seen[:, ray_dir.size : ray_dir.size + escaping.size]
    bottom[live] = seen[:, ray_dir.size + escaping.size :]
    return inside, top, bottom
