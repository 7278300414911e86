"""The tabulated forward model (harness.render.tabulated) on a small table of real single-scattering renders.

Error budget of a rendered node: half-float rounding 4.9e-4 plus media sampling
5.5e-4 (tests of the single-scattering renders), so about 1e-3 relative; a
cubic spline through nodes with that scatter overshoots it by up to ~1.5x, so
held-out slabs must agree with the closed form within 2e-3 relative (measured:
1.5e-3 at most over 500 slabs).
"""

import numpy as np
import pytest

from harness.render.cache import RenderCache
from harness.model.params import LeafParams
from harness.physics.single_scattering import slab_single_scattering
from harness.render.tabulated import TableAxes, TabulatedModel, held_out_slabs

AXES = TableAxes(tau=np.geomspace(0.02, 12.0, 5), u=np.linspace(0.0, 1.0, 4), g=np.array([0.0, 0.5, 0.9, 0.99]))


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    return TabulatedModel.build("single", axes=AXES, cache=RenderCache(tmp_path_factory.mktemp("cache")))


def relative_error(a, b):
    return np.abs(a - b) / np.abs(b).clip(1e-300)


def test_held_out_slabs_match_the_closed_form(table):
    slabs = held_out_slabs(500, AXES)
    got, exact = table(slabs), slab_single_scattering(slabs)
    assert relative_error(got.reflectance, exact.reflectance).max() < 2e-3
    assert relative_error(got.transmittance, exact.transmittance).max() < 2e-3


def test_nodes_return_the_rendered_values(table):
    """To the spline solve's precision (2e-7 relative measured), far below a render's 1e-3."""
    got = table(AXES.slabs())
    rendered = table.reflectance.ravel() > 0
    assert relative_error(got.reflectance[rendered], table.reflectance.ravel()[rendered]).max() < 1e-6
    rendered = table.transmittance.ravel() > 0
    assert relative_error(got.transmittance[rendered], table.transmittance.ravel()[rendered]).max() < 1e-6


def test_no_scattering_gives_zero(table):
    out = table(LeafParams(sigma_a=[0.5, 3.0], sigma_s=0.0, g=0.5))
    assert np.all(out.reflectance == 0) and np.all(out.transmittance == 0)


def test_thin_slabs_below_the_table_follow_the_first_order(table):
    thin = LeafParams(sigma_a=[1e-4, 2e-3], sigma_s=[5e-3, 1e-2], g=[0.3, 0.95])
    exact = slab_single_scattering(thin)
    assert relative_error(table(thin).reflectance, exact.reflectance).max() < 2e-3


def test_outside_the_table_is_refused(table):
    with pytest.raises(ValueError, match="optical thickness above"):
        table(LeafParams(sigma_a=10.0, sigma_s=3.0, g=0.5))
    table(LeafParams(sigma_a=6.3, sigma_s=6.0, g=0.5))  # within the 5% extrapolated at the bound
    with pytest.raises(ValueError, match="g outside"):
        table(LeafParams(sigma_a=1.0, sigma_s=1.0, g=-0.2))


@pytest.mark.parametrize("axes", [
    dict(tau=[0.1, 1.0, 2.0]),  # too few nodes
    dict(tau=[1.0, 0.5, 2.0, 3.0]),  # not increasing
    dict(u=[0.1, 0.4, 0.7, 1.0]),  # u must start at albedo 1
    dict(g=[-0.5, 0.0, 0.5, 0.9]),  # g below 0
])
def test_bad_axes_are_refused(axes):
    with pytest.raises(ValueError):
        TableAxes(**axes)


def test_check_renders_held_out_slabs(table, tmp_path):
    check = table.check(held_out_slabs(6, AXES, seed=11), cache=RenderCache(tmp_path))
    assert check.rendered_r.shape == (6,)
    assert max(check.max_relative_error) < 2e-3  # two renders of the same slab, one interpolated
    assert check.max_error_leaf_range[0] <= check.max_error[0]
