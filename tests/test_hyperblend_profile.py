"""HyperBlend's scene profile (harness.render.hyperblend_profile, povscenes/hyperblend/) with real renders."""

import numpy as np
import pytest

from harness.render.cache import RenderCache
from harness.render.hyperblend_profile import HYPERBLEND, PHYSICAL, ProfileSettings, profile_include, render_profile
from harness.model.params import LeafParams, ParameterError
from harness.physics.single_scattering import slab_single_scattering

SLABS = LeafParams(sigma_a=[0.8, 0.05], sigma_s=[2.0, 3.0], g=[0.3, 0.8])


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return RenderCache(tmp_path_factory.mktemp("profile-cache"))


def test_physical_profile_is_the_closed_form(cache):
    """Nadir rays, point sun, no world, ideal whites: the validation tolerance max(5e-4, 0.5%)."""
    got, exact = render_profile(SLABS, PHYSICAL, cache=cache), slab_single_scattering(SLABS)
    for a, b in ((got.reflectance, exact.reflectance), (got.transmittance, exact.transmittance)):
        assert np.all(np.abs(a - b) <= np.maximum(5e-4, 5e-3 * b))


def test_each_setting_moves_r_and_t_the_way_its_physics_says(cache):
    base = render_profile(SLABS, PHYSICAL, cache=cache)
    rough = render_profile(SLABS, ProfileSettings(rough_white=True), cache=cache)
    np.testing.assert_allclose(rough.reflectance, base.reflectance / 0.78, rtol=1e-3)  # white reads 0.78
    np.testing.assert_array_equal(rough.transmittance, base.transmittance)
    world = render_profile(SLABS, ProfileSettings(world_radiance=0.05), cache=cache)
    assert np.all(world.reflectance > base.reflectance)  # light from every side adds to what the camera sees
    oblique = render_profile(SLABS, ProfileSettings(perspective=True), cache=cache)
    assert np.all(oblique.reflectance > base.reflectance)  # longer slant paths through the slab scatter more back
    assert np.all(np.abs(oblique.reflectance / base.reflectance - 1) < 0.1)
    everything = render_profile(SLABS, HYPERBLEND, cache=cache)
    assert np.all(np.isfinite(everything.reflectance)) and np.all(everything.reflectance > 0)


def test_bad_settings_and_numbers_are_refused():
    with pytest.raises(ValueError):
        ProfileSettings(sun_angle_deg=-1)
    with pytest.raises(ValueError):
        ProfileSettings(world_radiance=5)
    with pytest.raises(ParameterError):
        profile_include(0, 1, PHYSICAL, (float("nan"), 1.0, 0.0))
    with pytest.raises(ValueError, match="unit-thickness"):
        render_profile(LeafParams(sigma_a=1.0, sigma_s=1.0, g=0.0, thickness=2.0), PHYSICAL)
