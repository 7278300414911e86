"""Successive orders of scattering: the pieces (height nodes, packing, settings) and
the POV-Ray transport step against exact line integrals.  The quadrature and the
phase function are tested in tests/test_quadrature.py and tests/test_phase.py."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import legendre

from harness.render.cache import RenderCache
from harness.render.transport import render_transport
from harness.scene.transport import RAY_GAP, TransportBatch
from harness.render.multiple_scattering import OrdersQuality, height_nodes, pack_orders_tiles
from harness.model.params import ParameterError
from harness.scene.batch import MediaQuality


def test_height_nodes_cover_the_slab_densest_at_the_faces():
    y = height_nodes(48)
    assert y[0] == 0.0 and y[-1] == pytest.approx(1.0)
    steps = np.diff(y)
    assert (steps > 0).all() and steps[0] < steps[len(steps) // 2] / 10


def test_packing_shares_tiles_only_for_equal_g_and_similar_extinction():
    g = np.array([0.5, 0.5, 0.5, 0.5, 0.0, 0.5])
    ext = np.array([1.0, 1.1, 1.2, 5.0, 1.0, 1.05])
    layout = pack_orders_tiles(g, ext, max_ratio=1.25)
    seen = layout.index[layout.index >= 0]
    assert sorted(seen) == list(range(6))
    for row, tile_g in zip(layout.index, layout.g):
        members = row[row >= 0]
        assert (g[members] == tile_g).all()
        assert ext[members].max() <= 1.25 * ext[members].min()


def test_orders_quality_refuses_bad_settings():
    with pytest.raises(ParameterError, match="streams"):
        OrdersQuality(streams=1)
    with pytest.raises(ParameterError, match="min_orders"):
        OrdersQuality(min_orders=50, max_orders=10)
    with pytest.raises(ParameterError, match="tolerance"):
        OrdersQuality(tolerance=float("nan"))


# --- the POV-Ray transport step ---------------------------------------------------


def exact_ray_integral(heights, source, extinction, y0, mu, upward):
    """Integral of the piecewise-linear source along the ray to y0 (per channel)."""
    x, w = legendre.leggauss(64)
    total = np.zeros(3)
    for a, b, sa, sb in zip(heights[:-1], heights[1:], source[:-1], source[1:]):
        lo, hi = (a, min(b, y0)) if upward else (max(a, y0), b)
        if hi <= lo:
            continue
        t = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
        s = sa[None, :] + (sb - sa)[None, :] * ((t - a) / (b - a))[:, None]
        attenuation = np.exp(-extinction[None, :] * np.abs(t - y0)[:, None] / mu)
        total += (0.5 * (hi - lo) * w[:, None] * s * attenuation / mu).sum(axis=0)
    return total


@pytest.mark.parametrize("extinction", [[0.3, 0.33, 0.36], [3.0, 3.3, 3.6], [20.0, 22.0, 24.0]])
def test_transport_render_matches_exact_line_integrals(tmp_path, extinction):
    """Rays up and down, vertical to grazing, through a curved source profile.

    The three channels differ by up to the packing ratio 1.25 (ray cut at 30 mean
    free paths of the lightest).  Budget: half-float output 4.9e-4 relative plus
    POV-Ray's media sampling (100 intervals x 3 samples over up to 30
    mean free paths); measured worst 4.3e-4, 8.4e-4, 1.0e-3 for the three cases.
    """
    heights = height_nodes(24)
    extinction = np.array(extinction)
    source = np.exp(-np.array([1.0, 2.0, 4.0])[None, :] * (1 - heights[:, None])) + 0.1 * heights[:, None]
    rays, expected = [], []
    for mu in (1.0, 0.6, 0.2, 0.05):
        sin = np.sqrt(1 - mu * mu)
        for k in (6, 12, 23):
            y = heights[k]
            path = min(30 / extinction.min(), y / mu)
            rays.append((0.0, y, path * sin + 1e-3, (0.0, y + RAY_GAP, 0.0), (sin, -mu, 0.0)))
            expected.append(exact_ray_integral(heights, source, extinction, y, mu, True))
        for k in (0, 12):
            y = heights[k]
            path = min(30 / extinction.min(), (1 - y) / mu)
            rays.append((y, 1.0, path * sin + 1e-3, (0.0, y - RAY_GAP, 0.0), (sin, mu, 0.0)))
            expected.append(exact_ray_integral(heights, source, extinction, y, mu, False))
    batch = TransportBatch(
        heights=heights,
        extinction=extinction[None, :],
        source=source[None],
        ray_tile=np.zeros(len(rays), dtype=int),
        ray_bottom=np.array([r[0] for r in rays]),
        ray_top=np.array([r[1] for r in rays]),
        ray_half_width=np.array([r[2] for r in rays]),
        ray_origin=np.array([r[3] for r in rays]),
        ray_direction=np.array([r[4] for r in rays]),
    )
    seen = render_transport(batch, MediaQuality(), RenderCache(tmp_path))
    expected = np.array(expected)
    visible = expected > 1e-4 * expected.max()  # below that, half floats lose digits
    assert visible.sum() >= 0.5 * visible.size
    np.testing.assert_allclose(seen[visible], expected[visible], rtol=1.5e-3)


def test_forward_refuses_unknown_scattering_and_detector():
    from harness.render.forward import forward
    from harness.model.params import LeafParams

    leaf = LeafParams(sigma_a=0.1, sigma_s=1.0)
    with pytest.raises(ParameterError, match="scattering must be one of"):
        forward(leaf, scattering="double")
    with pytest.raises(ParameterError, match="detector must be one of"):
        forward(leaf, scattering="multiple", detector="sphere")
    with pytest.raises(ParameterError, match="multiple"):
        forward(leaf, detector="hemispherical")
