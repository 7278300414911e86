"""The transport scene with dielectric faces (harness.scene.dielectric_transport and
harness.render.transport.render_dielectric_transport) against the closed form of one
direction: sources carried to a depth node, with every reflection at the faces."""

from __future__ import annotations

import numpy as np
import pytest

from harness.model.params import ParameterError
from harness.render.cache import RenderCache
from harness.render.dielectric_orders import OUTSIDE_GAP, interior_heights
from harness.render.transport import render_dielectric_transport
from harness.scene.batch import MediaQuality
from harness.scene.dielectric_transport import (
    CAVITY_RADIUS,
    DielectricTransportBatch,
    dielectric_transport_include,
)


def fresnel_reflectance(mu, index):
    """Unpolarised Fresnel reflectance from inside a medium of relative index ``index``
    at internal cosine ``mu`` (Born and Wolf, Principles of Optics, 1.5.3); 1 beyond
    the critical angle."""
    sin_out2 = index**2 * (1 - mu**2)
    if sin_out2 >= 1:
        return 1.0
    mu_out = np.sqrt(1 - sin_out2)
    rs = ((index * mu - mu_out) / (index * mu + mu_out)) ** 2
    rp = ((index * mu_out - mu) / (index * mu_out + mu)) ** 2
    return 0.5 * (rs + rp)


def exact_radiances(heights, up_source, down_source, k, mu, index, at):
    """Radiance travelling up and down at heights ``at`` in direction |mu|, and what
    leaves through the top and the bottom (times the Fresnel transmittance), for
    piecewise-linear sources and both faces reflecting: U(0) = R D(0), D(1) = R U(1)."""
    y = np.linspace(0, 1, 400001)
    s_up, s_down = np.interp(y, heights, up_source), np.interp(y, heights, down_source)

    def up_from_sources(h):
        m = y <= h
        return np.trapz(s_up[m] * np.exp(-k * (h - y[m]) / mu), y[m]) / mu

    def down_from_sources(h):
        m = y >= h
        return np.trapz(s_down[m] * np.exp(-k * (y[m] - h) / mu), y[m]) / mu

    r, e = fresnel_reflectance(mu, index), np.exp(-k / mu)
    top = (up_from_sources(1) + e * r * down_from_sources(0)) / (1 - (e * r) ** 2)  # up, just below the top
    bottom = (down_from_sources(0) + e * r * up_from_sources(1)) / (1 - (e * r) ** 2)
    up = [up_from_sources(h) + np.exp(-k * h / mu) * r * bottom for h in at]
    down = [down_from_sources(h) + np.exp(-k * (1 - h) / mu) * r * top for h in at]
    return np.array(up), np.array(down), (1 - r) * top, (1 - r) * bottom


def one_direction_batch(index, k, mu, heights, up_source, down_source, at):
    """Tile 0: light travelling up in |mu|; tile 1: down.  Inside rays at ``at``, then the
    exits through the top and the bottom face when |mu| escapes (as the driver places them)."""
    sin, tan = np.sqrt(1 - mu**2), np.sqrt(1 - mu**2) / mu
    origins, directions, tiles, inside, start = [], [], [], [], []
    for tile, sign in ((0, 1.0), (1, -1.0)):
        for h in at:
            camera = np.array([sin, -sign * mu, 0.0])
            first_leg = h if sign > 0 else 1 - h
            origins.append(np.array([(2 - first_leg) * tan, h, 0.0]) - CAVITY_RADIUS * camera)
            start.append((2 - first_leg) * tan)
            directions.append(camera)
            tiles.append(tile)
            inside.append(True)
    if index**2 * (1 - mu**2) < 1:
        mu_out = np.sqrt(1 - index**2 * (1 - mu**2))
        sin_out = index * sin
        for tile, sign in ((0, 1.0), (1, -1.0)):
            origins.append([tan - OUTSIDE_GAP * sin_out / mu_out, 1 + OUTSIDE_GAP if sign > 0 else -OUTSIDE_GAP, 0])
            start.append(tan)
            directions.append([sin_out, -sign * mu_out, 0])
            tiles.append(tile)
            inside.append(False)
    rays = len(tiles)
    sources = np.stack([up_source, down_source])[:, :, None] * np.ones(3)
    return DielectricTransportBatch(
        face_index=index, heights=heights, extinction=np.full((2, heights.size, 3), k), leg_width=np.full(2, tan),
        source_odd=sources, source_even=sources[::-1], ray_tile=np.array(tiles), ray_inside=np.array(inside),
        ray_x_min=np.full(rays, 0.5 * tan), ray_x_max=np.array(start) + 20 / k * sin + 1e-3,  # 20 mean free paths, as the driver
        ray_origin=np.array(origins, float), ray_direction=np.array(directions, float))


@pytest.mark.requires_povray
@pytest.mark.parametrize("index, k, mu", [
    (1.45, 0.7, 0.85),  # escapes: Fresnel reflection 0.05 at each face
    (1.45, 0.7, 0.5),   # trapped: totally reflected at both faces
    (1.45, 0.05, 0.3),  # trapped in a nearly clear slab: about 50 reflections
    (1.0, 4.0, 0.02),   # index-matched, grazing through a dense slab
    (1.33, 3.0, 0.2),   # trapped, dense
    (1.55, 0.2, 0.95),  # escapes, nearly normal
])
def test_rays_carry_every_reflection_at_the_faces(tmp_path, index, k, mu):
    heights = interior_heights(12)
    up_source = 1.0 + 0.8 * heights + 0.3 * np.sin(3 * heights)
    down_source = 0.4 + 1.5 * (1 - heights) ** 2
    at = heights[[0, 3, 6, 9, 11]]
    batch = one_direction_batch(index, k, mu, heights, up_source, down_source, at)
    seen = render_dielectric_transport(batch, MediaQuality(), RenderCache(tmp_path))[:, 0]
    up, down, top, bottom = exact_radiances(heights, up_source, down_source, k, mu, index, at)
    expected = np.concatenate([up, down] + ([[top, bottom]] if seen.size > 2 * at.size else []))
    # measured: at most 4.8e-4 relative over these cases (EXR half floats round to 2.4e-4)
    np.testing.assert_allclose(seen, expected, rtol=1e-3)


def test_include_holds_numbers_only_and_refuses_bad_batches():
    heights = interior_heights(6)
    src = np.ones(6)
    batch = one_direction_batch(1.4, 1.0, 0.9, heights, src, src, heights[:2])
    text = dielectric_transport_include(batch, MediaQuality())
    assert "#declare FaceIndex = 1.4;" in text and f"#declare CavityRadius = {CAVITY_RADIUS!r};" in text
    assert "RayInside = array[6] { 1, 1, 1, 1, 0, 0 }" in text
    fields = {name: getattr(batch, name) for name in batch.__dataclass_fields__}
    with pytest.raises(ParameterError, match="face index"):
        DielectricTransportBatch(**{**fields, "face_index": 0.5})
    with pytest.raises(ParameterError, match="non-finite"):
        DielectricTransportBatch(**{**fields, "extinction": np.full((2, 6, 3), np.nan)})
    with pytest.raises(ParameterError, match="leg width"):
        DielectricTransportBatch(**{**fields, "leg_width": np.zeros(2)})
    with pytest.raises(ParameterError, match="x_min < x_max"):
        DielectricTransportBatch(**{**fields, "ray_x_max": fields["ray_x_min"]})


def test_the_dielectric_scene_keys_only_its_own_renders():
    """Its files sit in a sub-folder: the index-matched scenes' cache keys (every file of
    povscenes/ itself) do not change with it."""
    from harness.scene.batch import SCENE_DIR, scene_files_digest
    from harness.scene.dielectric_transport import DIELECTRIC_SCENE

    assert DIELECTRIC_SCENE.name not in scene_files_digest(SCENE_DIR)
    assert DIELECTRIC_SCENE.name in scene_files_digest(DIELECTRIC_SCENE.parent, required=DIELECTRIC_SCENE.name)
