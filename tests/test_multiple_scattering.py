"""Successive orders of scattering: the pieces (quadrature, phase function, packing)
and the POV-Ray transport step against exact line integrals."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import legendre

from harness.render.cache import RenderCache
from harness.scene.transport import RAY_GAP, TransportBatch, render_transport
from harness.render.multiple_scattering import (
    OrdersQuality,
    delta_m_moments,
    hemisphere_quadrature,
    height_nodes,
    pack_orders_tiles,
    phase_matrix,
)
from harness.model.params import ParameterError
from harness.scene.batch import MediaQuality


def henyey_greenstein(cos_angle, g):
    return (1 - g * g) / (1 + g * g - 2 * g * cos_angle) ** 1.5


@pytest.mark.parametrize("streams", [2, 8, 16])
def test_quadrature_integrates_polynomials_of_degree_2m_minus_1(streams):
    mu, w = hemisphere_quadrature(streams)
    for degree in range(2 * streams):
        assert np.sum(w * mu**degree) == pytest.approx(1.0 / (degree + 1), rel=1e-12)


@pytest.mark.parametrize("g", [-0.5, 0.0, 0.5, 0.9])
def test_phase_matrix_is_normalised_and_reciprocal(g):
    streams = 16
    mu, w = hemisphere_quadrature(streams)
    both = np.concatenate([mu, -mu])
    _, moments = delta_m_moments(g, streams)
    p = phase_matrix(moments, both, both)
    # (1/2) sum_j w_j p(mu_i, mu_j) over both hemispheres = 1: scattering conserves energy
    assert 0.5 * p @ np.concatenate([w, w]) == pytest.approx(np.ones(2 * streams), abs=1e-10)
    np.testing.assert_allclose(p, p.T, atol=1e-10)


def test_phase_matrix_matches_azimuth_averaged_henyey_greenstein_for_moderate_g():
    """Without truncation (f ~ 0 for g = 0.3 and 2M = 32) the Legendre sum is HG itself."""
    g, streams = 0.3, 16
    f, moments = delta_m_moments(g, streams)
    assert f < 1e-16
    mu_out, mu_in = np.array([0.9, -0.4]), np.array([0.2, 0.7])
    phi, w_phi = legendre.leggauss(200)
    phi = np.pi * (phi + 1)
    w_phi = np.pi * w_phi / (2 * np.pi)
    for a in mu_out:
        for b in mu_in:
            cos = a * b + np.sqrt(1 - a * a) * np.sqrt(1 - b * b) * np.cos(phi)
            expected = np.sum(w_phi * henyey_greenstein(cos, g))
            assert phase_matrix(moments, [a], [b])[0, 0] == pytest.approx(expected, rel=1e-9)


def test_delta_m_keeps_the_first_2m_moments_of_the_full_phase_function():
    g, streams = 0.9, 8
    f, moments = delta_m_moments(g, streams)
    assert f == pytest.approx(g**16)
    # the delta (moment f for every l) plus the rest restores g**l
    np.testing.assert_allclose(f + (1 - f) * moments, g ** np.arange(16), rtol=1e-12)
    assert delta_m_moments(-0.5, streams)[0] == 0.0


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
