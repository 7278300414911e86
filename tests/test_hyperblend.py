"""HyperBlend's four parameters onto three physical quantities (no renders)."""

import numpy as np
import pytest

from harness.model.hyperblend import (
    DENSITY_SCALE,
    HYPERBLEND,
    LEAF_THICKNESS,
    MAX_DEPTH,
    MAX_G,
    PHYSICAL,
    degeneracy,
    fibre,
    hyperblend_to_leaf,
    parameterisation,
)


def test_renderable_values_follow_hyperblend_0_2():
    leaf = hyperblend_to_leaf(ad=0.5, sd=0.25, ai=0.8, mf=0.2)
    assert leaf.sigma_a[0] == pytest.approx(0.2 * 0.5 * 3000)
    assert leaf.sigma_s[0] == pytest.approx(0.8 * 0.25 * 3000)
    assert leaf.g[0] == pytest.approx(0.6)
    assert leaf.thickness[0] == LEAF_THICKNESS
    assert MAX_DEPTH == pytest.approx(6.0) and DENSITY_SCALE * LEAF_THICKNESS == pytest.approx(6.0)
    # mix factor 0 is pure scattering, 1 pure absorption
    assert hyperblend_to_leaf(1, 1, 0.5, 0).sigma_a[0] == 0
    assert hyperblend_to_leaf(1, 1, 0.5, 1).sigma_s[0] == 0


def test_anisotropy_is_clipped_into_forward_scattering():
    g = HYPERBLEND.physical([[0.5, 0.5, ai, 0.5] for ai in (0.0, 0.3, 0.5, 0.75, 1.0)])[:, 2]
    np.testing.assert_allclose(g, [0.0, 0.0, 0.0, 0.5, MAX_G])


def test_four_parameters_map_onto_three():
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(0.05, 0.95, (50, 2)), rng.uniform(0.55, 0.95, 50), rng.uniform(0.05, 0.95, 50)])
    d = degeneracy(x)
    assert (d.rank == 3).all()
    jac = HYPERBLEND.physical_jacobian(x)
    # the null direction changes no physical quantity
    np.testing.assert_allclose(np.einsum("kij,kj->ki", jac, d.null_direction), 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(d.null_direction, axis=1), 1)
    assert (degeneracy(x[:, [0, 1, 2]] * [3000, 3000, 0.9], PHYSICAL).rank == 3).all()


def test_a_fibre_of_hyperblend_points_is_one_leaf():
    q = np.array([1.2, 2.4, 0.3])
    points = fibre(q, points=9)
    assert np.ptp(points[:, 3]) > 0.3  # mix factors far apart
    assert (points >= 0).all() and (points <= 1 + 1e-12).all()
    np.testing.assert_allclose(HYPERBLEND.physical(points), np.tile(q, (9, 1)), atol=1e-12)
    leaves = HYPERBLEND.to_leaf(points)
    np.testing.assert_allclose(leaves.absorption_depth, 1.2)
    np.testing.assert_allclose(leaves.scattering_depth, 2.4)


def test_reach_is_a_triangle_in_optical_depth():
    assert HYPERBLEND.physical([1, 1, 0.5, 0.5])[0, :2].sum() == pytest.approx(MAX_DEPTH)
    with pytest.raises(ValueError, match="outside HyperBlend's reach"):
        HYPERBLEND.from_physical([4.0, 3.0, 0.0])
    with pytest.raises(ValueError, match="no HyperBlend point"):
        fibre([4.0, 3.0, 0.0])
    # PHYSICAL's box reaches further
    assert PHYSICAL.physical(PHYSICAL.search_upper)[0, :2].sum() == pytest.approx(2 * MAX_DEPTH)


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL])
def test_from_physical_round_trips(p):
    rng = np.random.default_rng(5)
    tau = rng.uniform(0, 3, (40, 2))
    q = np.column_stack([tau, rng.uniform(0, 0.95, 40)])
    np.testing.assert_allclose(p.physical(p.from_physical(q)), q, atol=1e-12)


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL])
def test_physical_jacobian_matches_differences(p):
    rng = np.random.default_rng(7)
    x = p.search_lower + (p.search_upper - p.search_lower) * rng.uniform(0.1, 0.9, (20, p.size))
    h = 1e-6 * (p.search_upper - p.search_lower)
    numeric = np.stack([(p.physical(x + h[j] * np.eye(p.size)[j]) - p.physical(x)) / h[j] for j in range(p.size)], -1)
    np.testing.assert_allclose(p.physical_jacobian(x), numeric, rtol=1e-5, atol=1e-8)


def test_search_box_drops_only_flat_stretches():
    lo, hi = HYPERBLEND.search_lower, HYPERBLEND.search_upper
    assert lo[2] == 0.5 and HYPERBLEND.physical([0.5, 0.5, hi[2], 0.5])[0, 2] == pytest.approx(MAX_G)
    np.testing.assert_array_equal(HYPERBLEND.clip([[2, -1, 0.1, 0.5]]), [[1, 0, 0.5, 0.5]])


def test_lookup_by_name():
    assert parameterisation("hyperblend") is HYPERBLEND
    assert parameterisation(PHYSICAL) is PHYSICAL
    with pytest.raises(ValueError, match="unknown parameterisation"):
        parameterisation("blender")
