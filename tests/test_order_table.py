"""Every albedo from one set of rendered orders (harness.render.order_table), against
direct successive-orders renders at that albedo and against adding-doubling."""

from __future__ import annotations

import numpy as np
import pytest

from harness.model.params import LeafParams, ParameterError
from harness.physics.adding_doubling import slab_adding_doubling
from harness.physics.phase import delta_m_fraction
from harness.physics.slab_table import table_nodes
from harness.render.cache import RenderCache
from harness.render.multiple_scattering import OrdersQuality, successive_orders
from harness.render.order_table import (
    ORDER_TABLE_QUALITY,
    OrderTable,
    order_sum,
    scaled_variables,
    star_nodes,
)

ALBEDOS = (0.3, 0.7, 0.95)


# --- no renders ---------------------------------------------------------------------


def test_order_sum_of_a_geometric_sequence_is_its_closed_form():
    """Sources S_k = lambda^(k-1) S_1 (one mode): the extrapolated sum at albedo w is the
    geometric series w A_1 / (1 - w lambda), for the MPE and the geometric tail alike."""
    lam, k = 0.8, 6
    s1 = np.array([1.0, 2.0, 0.5])
    vectors = np.stack([lam**i * s1 for i in range(k + 1)], axis=1)
    r = np.linalg.qr(vectors, mode="r")
    krylov = np.zeros((k + 1, k + 1))
    krylov[: r.shape[0]] = r
    exits = 0.3 * lam ** np.arange(k)[:, None] * np.ones((1, 2))
    for w in (0.2, 0.9, 1.0):
        expected = w * 0.3 / (1 - w * lam)
        np.testing.assert_allclose(order_sum(krylov, exits, w), expected, rtol=1e-10)
        np.testing.assert_allclose(order_sum(krylov, exits, w, tail="geometric"), expected, rtol=1e-10)
    assert (order_sum(krylov, exits, 0.0) == 0).all()
    with pytest.raises(ValueError, match="tail"):
        order_sum(krylov, exits, 0.5, tail="linear")


def test_scaled_variables_are_delta_m():
    tau_star, omega_star = scaled_variables([2.0, 2.0], [1.0, 0.5], 0.2)
    np.testing.assert_allclose(tau_star, [1.6, 1.8])
    np.testing.assert_allclose(omega_star, [1.0, 0.5 * 0.8 / 0.9])


def test_star_nodes_are_the_physical_nodes_for_small_f_and_extend_below_for_large_f():
    tau = np.exp(table_nodes(16, 2)[0])
    small = star_nodes(tau, delta_m_fraction(0.5, 32))
    np.testing.assert_allclose(small, tau, rtol=1e-9)
    f = delta_m_fraction(0.99, 64)  # 0.53
    large = star_nodes(tau, f)
    tau_star = large * (1 - f)
    assert tau_star[0] <= tau[0] * (1 - f) * 1.05 and large.max() <= 20.0
    assert np.all(np.diff(large) > 0)


def test_build_refuses_bad_input(tmp_path):
    with pytest.raises(ParameterError, match="detector"):
        OrderTable.build(0.5, 4, "sphere", cache=RenderCache(tmp_path))
    with pytest.raises(ParameterError, match="g must"):
        OrderTable.build(float("nan"), 4, cache=RenderCache(tmp_path))
    with pytest.raises(ParameterError, match="tau nodes"):
        OrderTable.build(0.5, tau=[1.0, 0.5, 2.0, 3.0], cache=RenderCache(tmp_path))
    with pytest.raises(ParameterError, match="tau nodes"):  # np.unique of sums: 0.1 twice, 1e-17 apart
        OrderTable.build(0.5, tau=[0.1, 0.1 + 1e-15, 1.0, 5.0], cache=RenderCache(tmp_path))
    assert star_nodes(np.array([0.1, 0.1 + 1e-15, 1.0, 5.0]), delta_m_fraction(0.5, 32)).size == 4


# --- against direct renders -----------------------------------------------------------

#: A coarse discretisation (4 streams, 16 height nodes): the invariant holds for any, and
#: with 4 streams g 0.9 has a large delta-M fraction f = 0.9**8 = 0.43.
COARSE = OrdersQuality(streams=4, forward_streams=4, depth_nodes=16)


@pytest.fixture(scope="module")
def coarse(tmp_path_factory):
    """Conservative delta-M slabs of tau* 0.25-4 at g 0.9 and the physical slabs of tau* 1 at
    albedo 0.3, 0.7, 0.95, with the conservative physical slab of the same tau as the albedo-0.7 one."""
    cache = RenderCache(tmp_path_factory.mktemp("orders"))
    g = 0.9
    table = OrderTable.build(g, tau=[0.5, 1.0, 2.0, 4.0], quality=COARSE, cache=cache)
    f = table.f
    omega = np.array(ALBEDOS + (1.0,))
    tau = 1.0 / (1.0 - np.array(ALBEDOS + (0.7,)) * f)  # tau* = 1 for the three albedos
    direct = successive_orders(LeafParams(tau * (1 - omega), tau * omega, g), COARSE, cache=cache, keep_orders=True)
    return table, direct, tau, omega


@pytest.mark.requires_povray
def test_every_order_is_omega_star_to_the_k_times_the_conservative_order(coarse):
    """Exactness, order by order: slab (tau, omega) of tau* = 1 has orders omega*^k A*_k(1),
    A*_k those of the conservative delta-M slab of tau* = 1, to 1e-6 relative (a scaled
    source renders the same pixels: the transport renders get the source normalised to
    max 1; measured 2e-15).  Summed with the MPE tail redone in the stored Krylov
    coordinates: within the direct run's own truncation estimate plus 1e-5 (the table's
    tail has the conservative slab's orders, more than the direct run's; measured
    worst 4e-8)."""
    table, direct, tau, omega = coarse
    np.testing.assert_array_equal(direct.order_exits[..., 2:], direct.order_hemispherical)
    node = int(np.flatnonzero(np.isclose(table.tau_star, 1.0))[0])
    _, omega_star = scaled_variables(tau[:3], omega[:3], table.f)
    for n, w in enumerate(omega_star):
        k = direct.orders[n]
        expected = w ** np.arange(1, k + 1)[:, None] * table.exits[node, :k]
        np.testing.assert_allclose(direct.order_exits[:k, n], expected, rtol=1e-6, atol=1e-12)
    summed = table.slab(tau[:3], omega[:3])
    for got, want in ((summed.reflectance, direct.hemispherical.reflectance[:3]),
                      (summed.transmittance, direct.hemispherical.transmittance[:3])):
        assert (np.abs(got - want) <= direct.truncation[:3] + 1e-5).all()


@pytest.mark.requires_povray
def test_in_physical_variables_the_orders_do_not_factor(coarse):
    """The delta-M remark: tau* depends on omega, so omega^k times the conservative slab
    of the same physical tau is not the slab's order k (at f 0.43, albedo 0.7: order 2
    of hemispherical R off by 33% measured, nadir R by 25%); in (tau*, omega*) it is exact (above)."""
    table, direct, tau, omega = coarse
    physical, conservative = 1, 3  # (tau, 0.7) and (tau, 1.0): the same physical tau
    naive = 0.7 ** 2 * direct.order_exits[1, conservative, 2]
    truth = direct.order_exits[1, physical, 2]
    assert abs(naive / truth - 1) > 0.1


# --- the tables built from order tables (synthetic orders, no render) -----------------


def synthetic_table(tau, g: float, detector: str = "hemispherical") -> OrderTable:
    """Order tables whose orders are one geometric mode per node: A_k = c lambda^(k-1)."""
    tau = np.asarray(tau, dtype=float)
    k = 8
    lam = tau / (1.0 + tau)  # thicker slabs decay slower
    exits = np.stack([np.outer(lam[i] ** np.arange(k), [0.01, 0.02, 0.1 + 0.01 * i, 0.05]) for i in range(tau.size)])
    krylov = np.zeros((tau.size, k + 1, k + 1))
    for i in range(tau.size):
        vectors = np.stack([lam[i] ** j * np.array([1.0, 0.5, 0.25]) for j in range(k + 1)], axis=1)
        krylov[i, :3] = np.linalg.qr(vectors, mode="r")
    first = np.stack([0.01 * tau, 0.02 * tau], axis=1) if detector == "nadir" else None
    return OrderTable(g, detector, 0.0, tau, tau, exits, krylov, np.full(tau.size, k), np.zeros(tau.size), first)


def test_slab_is_the_geometric_sum_at_the_nodes_and_refuses_outside():
    tau = np.array([0.5, 1.0, 2.0, 4.0])
    table = synthetic_table(tau, 0.5)
    lam = tau / (1 + tau)
    rt = table.slab(tau, 0.8)
    np.testing.assert_allclose(rt.reflectance, 0.8 * (0.1 + 0.01 * np.arange(4)) / (1 - 0.8 * lam), rtol=1e-10)
    np.testing.assert_allclose(rt.transmittance, 0.8 * 0.05 / (1 - 0.8 * lam), rtol=1e-10)
    nadir = table.with_detector("hemispherical")
    with pytest.raises(ValueError, match="first order"):
        nadir.with_detector("nadir")
    with pytest.raises(ParameterError, match="optical thickness"):
        table.slab(8.0, 0.5)
    with pytest.raises(ParameterError, match="albedo"):
        table.slab(1.0, 1.5)


def test_rendered_slab_table_from_orders_takes_the_order_sums_at_its_nodes():
    from harness.render.slab_table import RenderedSlabTable

    log_tau, u = table_nodes(4, 5)
    table = synthetic_table(np.exp(log_tau), 0.5)
    slab = RenderedSlabTable.from_orders(table, n_albedo=5)
    tt, uu = np.meshgrid(np.exp(log_tau), u, indexing="ij")
    expected = table.slab(tt, 1 - uu**2)
    np.testing.assert_allclose(slab.nodes[..., 0], expected.reflectance, rtol=1e-12)
    np.testing.assert_allclose(slab.nodes[..., 1], expected.transmittance, rtol=1e-12)
    with pytest.raises(ValueError, match="table_nodes"):
        RenderedSlabTable.from_orders(synthetic_table([0.5, 1.0, 2.0, 4.0], 0.5))


def test_tabulated_model_from_nadir_order_tables():
    from harness.render.order_table import tabulated_model
    from harness.render.tabulated import TableAxes

    # 4 tau x 5 u: a (tau, u) grid that is not square reads each slab where it lies
    axes = TableAxes(tau=np.array([0.5, 1.0, 2.0, 4.0]), u=np.linspace(0, 1, 5), g=np.array([0.0, 0.2, 0.4, 0.6]))
    tables = [synthetic_table(axes.tau, g, "nadir") for g in axes.g]
    model = tabulated_model(tables, axes)
    tt, uu = np.meshgrid(axes.tau, axes.u, indexing="ij")
    expected = tables[2].slab(tt, 1 - uu**2)
    np.testing.assert_allclose(model.reflectance[:, :, 2], expected.reflectance, rtol=1e-12)
    for i, j in ((0, 4), (3, 1), (2, 2)):
        one = tables[2].slab(axes.tau[i], 1 - axes.u[j] ** 2)
        assert model.reflectance[i, j, 2] == pytest.approx(float(one.reflectance), rel=1e-12)
        assert model.transmittance[i, j, 2] == pytest.approx(float(one.transmittance), rel=1e-12)
    # nadir: the first order omega B_1 plus orders 2+ (the sum less its first order)
    lam = axes.tau / (1 + axes.tau)
    w = 0.75
    row = 0.01 * axes.tau * w + w * 0.01 / (1 - w * lam) - w * 0.01
    np.testing.assert_allclose(tables[0].slab(axes.tau, w).reflectance, row, rtol=1e-10)
    with pytest.raises(ValueError, match="no order table"):
        tabulated_model(tables[:3], axes)


# --- against adding-doubling on the cross-validation grid (slow) -------------------------


@pytest.mark.slow
@pytest.mark.requires_povray
@pytest.mark.parametrize("g", [0.0, 0.5, 0.9])
def test_every_albedo_of_the_cross_validation_grid_from_its_conservative_slabs(tmp_path, g):
    """harness.validate.cross_validation's grid (tau 0.1, 1, 5, 20 x albedo 0.3-0.999) at one
    g from the 4 conservative slabs alone, against adding-doubling (hemispherical R and
    diffuse T).  Budget 0.003 (the rendered orders' discretisation; the forward model's
    own renders of this grid miss by up to 0.0035); measured worst, all at tau 20,
    albedo 0.999: g 0 R -0.0013, T -0.0006; g 0.5 -0.0013, -0.0005; g 0.9 -0.0011, -0.0010."""
    from harness.validate.cross_validation import crossval_grid

    grid = crossval_grid()
    grid = grid[np.flatnonzero(grid.g == g)]
    table = OrderTable.build(g, tau=np.unique(grid.optical_thickness.round(9)), cache=RenderCache(tmp_path))
    rt = table.slab(grid.optical_thickness, grid.albedo)
    ad = slab_adding_doubling(grid)
    assert np.abs(rt.reflectance - ad.reflectance).max() <= 0.003
    assert np.abs(rt.transmittance - ad.transmittance).max() <= 0.003


def test_asymmetry_engine_reads_each_table_at_its_own_g():
    from harness.render.order_table import asymmetry_engine

    log_tau, _ = table_nodes(4, 4)
    tables = [synthetic_table(np.exp(log_tau), g) for g in (0.0, 0.2, 0.4, 0.6)]
    engine = asymmetry_engine(tables, n_albedo=4)
    leaf = LeafParams(sigma_a=0.1, sigma_s=0.9, g=0.4)
    from harness.render.slab_table import RenderedSlabTable

    alone = RenderedSlabTable.from_orders(tables[2], n_albedo=4)(leaf)
    np.testing.assert_allclose(engine(leaf).reflectance, alone.reflectance, rtol=1e-12)


@pytest.mark.slow
@pytest.mark.requires_povray
def test_a_table_built_from_orders_is_its_direct_renders_at_other_albedos(tmp_path):
    """``build_tabulated_model`` at a coarse discretisation (4 streams, 16 height nodes) on
    5 tau x 9 u x 4 g nodes, read at its tau and g nodes but albedos 0.9 and 0.97 (between its
    u nodes), against :func:`harness.render.forward.forward` of the same discretisation: what
    is left is the spline in u, the orders' spline in ln tau* and their tail.  Measured
    (2026-12-21, 8 slabs): |dR| <= 8.1e-4, |dT| <= 1.7e-3 (tau 4, albedo 0.97, g 0.6); 5e-3
    allows three times that."""
    from harness.render.forward import forward
    from harness.render.order_table import build_tabulated_model
    from harness.render.tabulated import TableAxes

    cache = RenderCache(tmp_path)
    axes = TableAxes(tau=np.geomspace(0.1, 4.0, 5), u=np.linspace(0.0, 1.0, 9), g=np.array([0.0, 0.3, 0.6, 0.8]))
    model = build_tabulated_model(axes, quality=COARSE, cache=cache, workers=2)
    assert model.reflectance.shape == axes.shape and model.render_seconds > 0
    tau = np.repeat(axes.tau[1:], 2)
    omega = np.tile([0.9, 0.97], 4)
    g = np.array([0.3, 0.3, 0.6, 0.6, 0.0, 0.0, 0.3, 0.6])
    slabs = LeafParams(tau * (1 - omega), tau * omega, g)
    direct = forward(slabs, scattering="multiple", detector="nadir", orders=COARSE, cache=cache)
    got = model(slabs)
    np.testing.assert_allclose(got.reflectance, direct.reflectance, atol=5e-3, rtol=0)
    np.testing.assert_allclose(got.transmittance, direct.transmittance, atol=5e-3, rtol=0)
    with pytest.raises(ParameterError, match="detector"):
        build_tabulated_model(axes, detector="sphere", quality=COARSE, cache=cache)
