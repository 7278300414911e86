"""harness.physics.asymmetry_interpolation against exact adding-doubling at g between the nodes."""

import numpy as np
import pytest

from harness.model.params import LeafParams
from harness.model.result import SlabOptics
from harness.physics.adding_doubling import index_matched_fluxes
from harness.physics.asymmetry_interpolation import G_MAX, G_NODES, AsymmetryInterpolated, lagrange_weights


def _exact(params: LeafParams) -> SlabOptics:
    """iadpython adding-doubling of index-matched slabs of one g (the oracle)."""
    (g,) = np.unique(params.g)
    f = index_matched_fluxes(float(g), params.optical_thickness, params.albedo, 32)
    return SlabOptics(f[:, 0], f[:, 1], np.exp(-params.optical_thickness), f[:, 2], f[:, 3])


def test_weights_reproduce_cubics_in_x_and_nodes_exactly():
    x = lambda g: -np.log1p(-g)  # noqa: E731
    for g in (0.1, 0.55, 0.9, 0.94):
        idx, w = lagrange_weights(g)
        assert w.sum() == pytest.approx(1.0, abs=1e-12)
        xn = x(np.asarray(G_NODES)[idx])
        assert w @ xn**3 == pytest.approx(x(g) ** 3, rel=1e-10)
    idx, w = lagrange_weights(0.5)
    assert list(w) == [1.0] and G_NODES[idx[0]] == 0.5
    with pytest.raises(ValueError, match="outside"):
        lagrange_weights(G_MAX + 0.01)


def test_interpolated_fluxes_match_adding_doubling_between_nodes():
    rng = np.random.default_rng(11)
    n = 40
    tau = np.exp(rng.uniform(np.log(0.05), np.log(20.0), n))
    albedo = 1.0 - 0.999 * rng.uniform(0.0, 1.0, n) ** 2
    engine = AsymmetryInterpolated({g: _exact for g in G_NODES})
    worst = 0.0
    for g in (0.12, 0.58, 0.83, 0.885, 0.94):
        p = LeafParams(tau * (1 - albedo), tau * albedo, g)
        got, want = engine(p), _exact(p)
        for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
            worst = max(worst, float(np.max(np.abs(getattr(got, name) - getattr(want, name)))))
        np.testing.assert_allclose(got.unscattered_transmittance, np.exp(-tau), rtol=1e-12)
    # measured on these slabs: 1.6e-4 (the docstring's figure); the budget adds 25% for the rounding of another BLAS
    assert worst < 2e-4


def _coarse_engine_and_slabs(seed: int, n: int):
    """A small adding-doubling table at every g node, its interpolating engine, and n random slabs
    (tau 0.02-19, albedo 0-0.999)."""
    from harness.physics.slab_table import AddingDoublingTable

    table = AddingDoublingTable(n_tau=12, n_albedo=12, quad_pts=8)
    rng = np.random.default_rng(seed)
    tau = np.exp(rng.uniform(np.log(0.02), np.log(19.0), n))
    return table, AsymmetryInterpolated({g: table for g in G_NODES}), tau, rng.uniform(0.0, 0.999, n)


def test_grid_read_is_the_weighted_sum_of_the_node_engines():
    # the fast path (one grid position, a bilinear read per node) against each node's own lookup
    table, engine, tau, omega = _coarse_engine_and_slabs(seed=3, n=50)
    for g in (0.13, 0.5, 0.88):
        params = LeafParams((1 - omega) * tau, omega * tau, g, 1.0)
        fast = engine(params)
        idx, weights = lagrange_weights(g, G_NODES)
        for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
            slow = sum(w * getattr(table(LeafParams((1 - omega) * tau, omega * tau, G_NODES[j], 1.0)), name)
                       for j, w in zip(idx, weights))
            np.testing.assert_allclose(getattr(fast, name), slow, rtol=0, atol=1e-14)


def test_mixed_asymmetries_and_a_pickled_engine_read_the_same_values():
    # slabs of several g in one call read as each g alone; an engine sent to a worker process
    # leaves its per-g cache behind and reads the same numbers
    import pickle

    _, engine, tau, omega = _coarse_engine_and_slabs(seed=5, n=40)
    g = np.where(np.arange(40) % 2 == 0, 0.31, 0.72)
    mixed = engine(LeafParams((1 - omega) * tau, omega * tau, g, 1.0))
    copy = pickle.loads(pickle.dumps(engine))
    assert copy._grids == {}
    for value in (0.31, 0.72):
        sel = g == value
        alone = copy(LeafParams((1 - omega[sel]) * tau[sel], omega[sel] * tau[sel], value, 1.0))
        for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
            np.testing.assert_array_equal(getattr(mixed, name)[sel], getattr(alone, name))
