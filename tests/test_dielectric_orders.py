"""Successive orders through POV-Ray's dielectric faces (harness.render.dielectric_orders)
against iadpython's adding-doubling with Fresnel boundaries, an independent exact solver
(harness.physics.dielectric_slab.dielectric_slab: iadpython's Sample(n=...), 24 Radau points)."""

from __future__ import annotations

import numpy as np
import pytest

from harness.model.params import LeafParams, ParameterError
from harness.physics.adding_doubling import stacked_slabs_fluxes
from harness.physics.dielectric_slab import dielectric_slab, unscattered_transmittance
from harness.render.cache import RenderCache
from harness.render.dielectric_orders import (
    FACE_CLEARANCE,
    dielectric_successive_orders,
    interior_heights,
    layer_heights,
)
from harness.render.multiple_scattering import OrdersQuality

#: What a leaf model needs: POV-Ray within 0.005 of the exact R and T.
TARGET = 0.005
#: The slabs' budget at default quality: measured 4.2e-4 over 18 slabs (below), with room.
ORDERS_TOLERANCE = 1.5e-3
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


def test_two_layers_meet_at_a_repeated_node():
    y, layer = layer_heights(48, 2)
    assert y.size == 48 and np.all(np.diff(y) >= 0)
    assert np.count_nonzero(np.diff(y) == 0) == 1 and y[23] == y[24] == 0.5
    assert (layer[:24] == 1).all() and (layer[24:] == 0).all()  # the lower layer first, from the bottom
    assert y[0] == pytest.approx(FACE_CLEARANCE) and y[-1] == pytest.approx(1 - FACE_CLEARANCE)


def test_refuses_bad_indices_before_rendering(tmp_path):
    leaves = slabs([1.0, 2.0], [0.9, 0.9], 0.5)
    for bad in (0.9, 2.5, float("nan")):
        with pytest.raises(ParameterError, match="refractive indices"):
            dielectric_successive_orders(leaves, bad, cache=RenderCache(tmp_path))
    with pytest.raises(ParameterError, match="one refractive index per slab"):
        dielectric_successive_orders(leaves, [1.4, 1.4, 1.4], cache=RenderCache(tmp_path))
    with pytest.raises(ParameterError, match="lower layer"):
        dielectric_successive_orders(leaves, 1.4, lower_layer=slabs([1.0, 2.0], [0.9, 0.9], 0.3),
                                     cache=RenderCache(tmp_path))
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
    """Default quality, tau 0.5-4, albedo 0.5-0.999: measured (2026-12-21) |dR| <= 4.2e-4,
    |dT| <= 2.4e-4 (largest at tau 3, albedo 0.999, low); 2-5 min on one core per case."""
    tau = np.array([0.5, 1.0, 2.0, 4.0, 1.0, 3.0])
    albedo = np.array([0.9, 0.9, 0.99, 0.95, 0.5, 0.999])
    got = dielectric_successive_orders(slabs(tau, albedo, g), index, cache=RenderCache(tmp_path))
    r, t = exact(tau, albedo, g, index)
    np.testing.assert_allclose(got.reflectance, r, atol=ORDERS_TOLERANCE)
    np.testing.assert_allclose(got.transmittance, t, atol=ORDERS_TOLERANCE)


def two_layer_leaves(g):
    """Whole-leaf optical depths and the upper layer's shares: absorption on top or below,
    scattering split unevenly, and two equal halves of a bright thick leaf."""
    tau_a, tau_s = np.array([0.05, 0.3, 1.0, 0.02]), np.array([3.0, 3.0, 2.0, 6.0])
    fa, fs = np.array([0.8, 0.2, 0.5, 0.5]), np.array([0.3, 0.7, 0.5, 0.5])
    top = LeafParams(sigma_a=fa * tau_a, sigma_s=fs * tau_s, g=np.full(4, g))
    low = LeafParams(sigma_a=(1 - fa) * tau_a, sigma_s=(1 - fs) * tau_s, g=np.full(4, g))
    return top, low


@pytest.mark.requires_povray
def test_two_equal_layers_are_the_slab_with_its_faces(tmp_path):
    """The layered path with faces: two equal halves at n 1.45 against iadpython's one slab
    (coarse: 8 streams, 24 nodes).  Measured |dR| <= 3e-5, |dT| <= 1.2e-4."""
    half = slabs([0.6], [0.9], 0.5)
    quality = OrdersQuality(streams=8, depth_nodes=24)
    got = dielectric_successive_orders(half, 1.45, quality, lower_layer=half, cache=RenderCache(tmp_path))
    r, t = exact([1.2], [0.9], 0.5, 1.45)
    np.testing.assert_allclose(got.reflectance, r, atol=COARSE_TOLERANCE)
    np.testing.assert_allclose(got.transmittance, t, atol=COARSE_TOLERANCE)


@pytest.mark.requires_povray
@pytest.mark.slow
@pytest.mark.parametrize("g", [0.5, 0.85])
def test_two_layers_match_the_exact_adding_of_their_matrices(tmp_path, g):
    """Two index-matched layers against adding-doubling's matrix adding of the same layers
    (harness.physics.adding_doubling.stacked_slabs_fluxes), where the loop's two_layer effect
    (diffuse light between the layers) misses by up to 0.012 at g 0.5 and 0.051 at g 0.85.
    Measured (2026-12-21): |dR| <= 0.0035, |dT| <= 0.0017 at g 0.5, 0.0013 at g 0.85 (the bright
    thick leaf, both low)."""
    top, low = two_layer_leaves(g)
    got = dielectric_successive_orders(top, 1.0, lower_layer=low, cache=RenderCache(tmp_path))
    tau = np.stack([top.optical_thickness, low.optical_thickness], axis=1)
    albedo = np.stack([top.sigma_s, low.sigma_s], axis=1) / tau
    r, t = stacked_slabs_fluxes(g, tau, albedo).T
    np.testing.assert_allclose(got.reflectance, r, atol=TARGET)
    np.testing.assert_allclose(got.transmittance, t, atol=TARGET)
