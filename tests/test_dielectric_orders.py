"""Successive orders through POV-Ray's dielectric faces (harness.render.dielectric_orders)
against iadpython's adding-doubling with Fresnel boundaries, an independent exact solver
(harness.physics.dielectric_slab.dielectric_slab: iadpython's Sample(n=...), 24 Radau points)."""

from __future__ import annotations

import numpy as np
import pytest

from harness.model.params import LeafParams, ParameterError
from harness.physics.dielectric_slab import dielectric_slab, unscattered_transmittance
from harness.render.cache import RenderCache
from harness.render.dielectric_orders import FACE_CLEARANCE, dielectric_successive_orders, interior_heights
from harness.render.multiple_scattering import OrdersQuality

#: What a leaf model needs: POV-Ray within 0.005 of the exact R and T.
TARGET = 0.005
#: The fast case's budget: measured |dR| <= 4.7e-5 and |dT| <= 1.1e-4, with room for
#: another machine's POV-Ray build.
COARSE_TOLERANCE = 3e-4


def slabs(tau, albedo, g):
    tau, albedo = np.asarray(tau, float), np.asarray(albedo, float)
    return LeafParams(sigma_a=tau * (1 - albedo), sigma_s=tau * albedo, g=np.full(tau.size, g))


def exact(tau, albedo, g, index):
    rows = [dielectric_slab(t, a, g, index) for t, a in zip(tau, albedo)]
    return (np.array([float(r.reflectance[0]) for r in rows]), np.array([float(r.transmittance[0]) for r in rows]))


def test_depth_nodes_leave_room_for_the_cavities():
    y = interior_heights(48)
    assert y[0] == pytest.approx(FACE_CLEARANCE) and y[-1] == pytest.approx(1 - FACE_CLEARANCE)
    assert np.all(np.diff(y) > 0)


def test_refuses_bad_indices_before_rendering(tmp_path):
    leaves = slabs([1.0, 2.0], [0.9, 0.9], 0.5)
    for bad in (0.9, 2.5, float("nan")):
        with pytest.raises(ParameterError, match="refractive indices"):
            dielectric_successive_orders(leaves, bad, cache=RenderCache(tmp_path))
    with pytest.raises(ParameterError, match="one refractive index per slab"):
        dielectric_successive_orders(leaves, [1.4, 1.4, 1.4], cache=RenderCache(tmp_path))
    assert not any(tmp_path.iterdir())  # nothing rendered


@pytest.mark.requires_povray
def test_coarse_orders_match_adding_doubling_with_fresnel_faces(tmp_path):
    """The fast subset: 8 streams, 24 depth nodes, two slabs at n 1.45 (about 10 s).
    Measured: |dR| <= 4.7e-5, |dT| <= 1.1e-4 (both low)."""
    tau, albedo, g, index = np.array([1.0, 1.1]), np.array([0.9, 0.8]), 0.5, 1.45
    quality = OrdersQuality(streams=8, depth_nodes=24)
    got = dielectric_successive_orders(slabs(tau, albedo, g), index, quality, cache=RenderCache(tmp_path))
    r, t = exact(tau, albedo, g, index)
    np.testing.assert_allclose(got.reflectance, r, atol=COARSE_TOLERANCE)
    np.testing.assert_allclose(got.transmittance, t, atol=COARSE_TOLERANCE)
    np.testing.assert_allclose(got.unscattered_transmittance, unscattered_transmittance(tau, index), rtol=1e-12)
    assert (got.collimated_reflectance > 0.0337).all()  # at least the face's own (0.45/2.45)**2
    assert (got.truncation < quality.tolerance).all()


@pytest.mark.requires_povray
@pytest.mark.slow
@pytest.mark.parametrize("g, index", [(0.0, 1.33), (0.5, 1.45), (0.8, 1.55)])
def test_orders_match_adding_doubling_with_fresnel_faces(tmp_path, g, index):
    """Default quality, tau 0.5-4, albedo 0.5-0.999: measured |dR| <= 0.0019, |dT| <= 0.0018
    (largest at tau 3, albedo 0.999, both low), each g about 2 min on one core."""
    tau = np.array([0.5, 1.0, 2.0, 4.0, 1.0, 3.0])
    albedo = np.array([0.9, 0.9, 0.99, 0.95, 0.5, 0.999])
    got = dielectric_successive_orders(slabs(tau, albedo, g), index, cache=RenderCache(tmp_path))
    r, t = exact(tau, albedo, g, index)
    np.testing.assert_allclose(got.reflectance, r, atol=TARGET)
    np.testing.assert_allclose(got.transmittance, t, atol=TARGET)
