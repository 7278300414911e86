"""Slab engines and the effect library against exact limits and PROSPECT's own formulas."""

from __future__ import annotations

import numpy as np
import pytest

from harness.model.biochemistry import LeafBiochemistry
from harness.loop.effects import EFFECTS, bandpass, simulate
from harness.model.result import SlabOptics
from harness.physics.single_scattering import single_scattering_optics
from harness.physics.slab_table import AddingDoublingTable, adding_doubling_optics
from harness.render.slab_table import PovraySlabModel
from harness.model.params import LeafParams

RNG = np.random.default_rng(5)
TAU = np.exp(RNG.uniform(np.log(0.3), np.log(20.0), 40))
ALBEDO = RNG.uniform(0.0, 1.0, 40)
RANDOM = LeafParams(sigma_a=TAU * (1 - ALBEDO), sigma_s=TAU * ALBEDO, g=0.5)


def test_table_matches_the_exact_solver():
    table, exact = AddingDoublingTable()(RANDOM), adding_doubling_optics(RANDOM)
    for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
        assert np.abs(getattr(table, name) - getattr(exact, name)).max() < 3e-5, name


def test_conservative_slab_loses_nothing():
    p = LeafParams(sigma_a=0.0, sigma_s=[0.5, 3.0, 15.0], g=0.5)
    for optics in (AddingDoublingTable()(p), adding_doubling_optics(p)):
        np.testing.assert_allclose(optics.reflectance + optics.transmittance, 1.0, atol=1e-4)
        np.testing.assert_allclose(optics.diffuse_reflectance + optics.diffuse_transmittance, 1.0, atol=1e-4)


def test_single_scattering_is_the_first_order_of_adding_doubling():
    omega = 1e-3
    tau = np.array([0.1, 1.0, 5.0])
    p = LeafParams(sigma_a=tau * (1 - omega), sigma_s=tau * omega, g=0.5)
    ss, ad = single_scattering_optics(p), adding_doubling_optics(p)
    np.testing.assert_allclose(ss.reflectance, ad.reflectance, rtol=4e-3)
    np.testing.assert_allclose(ss.diffuse_part_of_transmittance, ad.diffuse_part_of_transmittance, rtol=4e-3)
    np.testing.assert_allclose(ss.diffuse_reflectance, ad.diffuse_reflectance, rtol=4e-3)
    np.testing.assert_allclose(ss.diffuse_transmittance, ad.diffuse_transmittance, rtol=4e-3)
    # and far below it when the slab scatters a lot
    bright = LeafParams(sigma_a=0.1, sigma_s=3.0, g=0.5)
    assert single_scattering_optics(bright).reflectance[0] < 0.6 * adding_doubling_optics(bright).reflectance[0]


def test_bandpass():
    grid = np.arange(400.0, 2501.0)
    line = 0.3 + 1e-4 * (grid - 400)
    wl = np.arange(500.0, 2400.0, 10.0)
    np.testing.assert_allclose(bandpass(line, grid, wl, 10.0, 0.0), np.interp(wl, grid, line), atol=1e-12)
    np.testing.assert_allclose(bandpass(line, grid, wl, 0.05, 3.0), np.interp(wl + 3.0, grid, line), atol=1e-12)
    peak = np.exp(-0.5 * ((grid - 1000) / 2.0) ** 2)
    smoothed = bandpass(peak, grid, grid, 10.0, 0.0)
    assert smoothed.max() < 0.5 and smoothed.sum() == pytest.approx(peak.sum(), rel=1e-6)


def test_bandpass_of_a_stack_equals_each_row_on_its_own_to_the_bit():
    # the Jacobian passes all its chain-rule columns through the instrument in one call
    grid = np.arange(400.0, 2451.0, 5.0)
    rows = np.random.default_rng(3).random((5, grid.size))
    wl = np.arange(402.5, 2440.0, 7.5)
    for fwhm, offset in ((5.0, 0.0), (12.0, -2.5), (0.001, 3.0)):  # the last one unsmoothed
        stacked = bandpass(rows, grid, wl, fwhm, offset)
        assert stacked.shape == (5, wl.size)
        for row, out in zip(rows, stacked):
            np.testing.assert_array_equal(out, bandpass(row, grid, wl, fwhm, offset))


def test_simulate_switches():
    leaf = LeafBiochemistry()
    wl = np.arange(400.0, 2451.0, 10.0)
    plain = simulate(leaf, wl, ("multiple_scattering",))
    sphere = simulate(leaf, wl, ("multiple_scattering", "sphere_detection"))
    assert np.all(sphere.transmittance >= plain.transmittance)
    np.testing.assert_array_equal(sphere.reflectance, plain.reflectance)
    everything = simulate(leaf, wl, tuple(e for e in EFFECTS if e not in ("dielectric_faces", "plate_stack")),
                          {"surface.alpha_deg": 50.0, "bandpass.fwhm_nm": 8.0})
    assert np.all(everything.reflectance + everything.transmittance <= 1.0)
    single = simulate(leaf, wl, ("sphere_detection",))
    assert np.all(single.reflectance[wl > 800] < sphere.reflectance[wl > 800])
    with pytest.raises(ValueError, match="unknown effect"):
        simulate(leaf, wl, ("fluorescence",))
    with pytest.raises(ValueError, match="no switched-on effect"):
        simulate(leaf, wl, ("multiple_scattering",), {"surface.alpha_deg": 30.0})


def test_custom_engine_is_used():
    calls = []

    def engine(params):
        calls.append(len(params))
        return AddingDoublingTable()(params)

    simulate(LeafBiochemistry(), [500.0, 800.0], ("multiple_scattering",), engine=engine)
    assert calls


@pytest.mark.requires_povray
@pytest.mark.slow  # 16-28 s on 2 cores: every order of scattering of two slabs is a render
def test_povray_engine_agrees_with_adding_doubling(tmp_path):
    from harness.render.cache import RenderCache

    p = LeafParams(sigma_a=[0.05, 2.0], sigma_s=[3.0, 3.0], g=0.5)
    pov = PovraySlabModel(forward_kwargs={"cache": RenderCache(tmp_path)})(p)
    exact = adding_doubling_optics(p)
    assert isinstance(pov, SlabOptics)
    # measured: |dR| 6.2e-4, |dT| 4.5e-4 (the slab of albedo 0.98)
    np.testing.assert_allclose(pov.reflectance, exact.reflectance, atol=2e-3)
    np.testing.assert_allclose(pov.transmittance, exact.transmittance, atol=2e-3)


def test_rendered_table_reads_its_nodes_like_the_adding_doubling_table():
    """RenderedSlabTable's lookup, fed adding-doubling values at its nodes (no renders), is the
    adding-doubling table's; it pickles with its node values only; another g is refused."""
    import pickle

    from harness.physics.adding_doubling import index_matched_fluxes
    from harness.physics.slab_table import table_nodes
    from harness.render.slab_table import RenderedSlabTable

    log_tau, u = table_nodes(48, 48)
    tt, uu = (a.ravel() for a in np.meshgrid(np.exp(log_tau), u, indexing="ij"))
    nodes = index_matched_fluxes(0.5, tt, 1.0 - uu**2, 32)
    nodes[:, 1] -= np.exp(-tt)  # collimated T: the diffuse part, as forward() renders it
    table = RenderedSlabTable(0.5, nodes.reshape(48, 48, 4))
    got, want = table(RANDOM), AddingDoublingTable()(RANDOM)
    for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), atol=1e-12)
    copy = pickle.loads(pickle.dumps(table))
    assert set(vars(copy)) == {"g", "nodes", "seconds"} and np.array_equal(copy(RANDOM).reflectance, got.reflectance)
    with pytest.raises(ValueError, match="g = 0.5"):
        table(LeafParams(sigma_a=1.0, sigma_s=1.0, g=0.3))


@pytest.mark.slow  # 22 adding-doubling tables of 2,304 slabs: about 25 s of CPU
def test_free_g_engine_over_rendered_tables_is_the_adding_doubling_one():
    """The free-g POV-Ray engine (rendered tables at every g node, interpolated in g), fed
    adding-doubling values at its nodes (no renders), reads like the default engine, pickled too."""
    import pickle

    from harness.loop.effects import _default_engine
    from harness.physics.adding_doubling import index_matched_fluxes
    from harness.physics.asymmetry_interpolation import G_NODES, AsymmetryInterpolated
    from harness.physics.slab_table import table_nodes
    from harness.render.slab_table import RenderedSlabTable

    log_tau, u = table_nodes(48, 48)
    tt, uu = (a.ravel() for a in np.meshgrid(np.exp(log_tau), u, indexing="ij"))
    tables = {}
    for g in G_NODES:
        nodes = index_matched_fluxes(g, tt, 1.0 - uu**2, 32)
        nodes[:, 1] -= np.exp(-tt)
        tables[g] = RenderedSlabTable(g, nodes.reshape(48, 48, 4))
    engine = pickle.loads(pickle.dumps(AsymmetryInterpolated(tables)))
    p = LeafParams(RANDOM.sigma_a, RANDOM.sigma_s, 0.81)
    got, want = engine(p), _default_engine()(p)
    for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), atol=1e-12)


def test_plate_stack_in_the_chain_is_prospect_d():
    prosail = pytest.importorskip("prosail")
    leaf = LeafBiochemistry(chlorophyll=45.0, carotenoids=9.0, anthocyanins=1.5, brown=0.1, water=0.015,
                            dry_matter=0.006, scattering=3.0, g=0.8)  # slab fields: no influence
    wl = np.arange(400.0, 2501.0, 7.0)
    sim = simulate(leaf, wl, ("multiple_scattering", "sphere_detection", "plate_stack"), {"plate_stack.plates": 1.8})
    _, r, t = prosail.run_prospect(1.8, 45.0, 9.0, 0.1, 0.015, 0.006, ant=1.5, prospect_version="D")
    np.testing.assert_allclose(sim.reflectance, r[(wl - 400).astype(int)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.transmittance, t[(wl - 400).astype(int)], rtol=0, atol=1e-12)
    other = simulate(leaf.replace(scattering=0.5, scattering_exponent=1.0, g=0.1), wl,
                     ("multiple_scattering", "sphere_detection", "plate_stack"), {"plate_stack.plates": 1.8})
    assert np.array_equal(other.reflectance, sim.reflectance)


def test_coefficient_blend_reaches_prospect_5():
    # at weight 1 the pile of plates is prosail's PROSPECT-5 (an independent implementation);
    # at weight 0 the chain is PROSPECT-D's, bit for bit
    prosail = pytest.importorskip("prosail")
    leaf = LeafBiochemistry(chlorophyll=45.0, carotenoids=9.0, anthocyanins=0.0, brown=0.1, water=0.015,
                            dry_matter=0.006)
    wl = np.arange(400.0, 2501.0, 7.0)
    pile = ("multiple_scattering", "sphere_detection", "plate_stack", "coefficient_blend")
    sim = simulate(leaf, wl, pile, {"plate_stack.plates": 1.8, "coefficient_blend.prospect5_weight": 1.0})
    _, r, t = prosail.run_prospect(1.8, 45.0, 9.0, 0.1, 0.015, 0.006, prospect_version="5")
    np.testing.assert_allclose(sim.reflectance, r[(wl - 400).astype(int)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.transmittance, t[(wl - 400).astype(int)], rtol=0, atol=1e-12)
    slab = ("multiple_scattering", "sphere_detection", "surface", "bandpass")
    plain = simulate(leaf, wl, slab)
    zero = simulate(leaf, wl, slab + ("coefficient_blend",), {"coefficient_blend.prospect5_weight": 0.0})
    assert np.array_equal(plain.reflectance, zero.reflectance) and np.array_equal(plain.transmittance, zero.transmittance)
    half = simulate(leaf, wl, slab + ("coefficient_blend",), {"coefficient_blend.prospect5_weight": 0.5})
    assert np.abs(half.reflectance - plain.reflectance).max() > 1e-3  # the calibrations differ beyond noise


def test_plate_stack_excludes_the_slab_structures_and_needs_the_sphere():
    from harness.loop.effects import compatible, fitted_fields

    base = ("multiple_scattering", "sphere_detection")
    assert compatible(base + ("plate_stack", "bandpass"))
    for other in ("surface", "two_layer", "dielectric_faces"):
        assert not compatible(base + ("plate_stack", other))
    assert not compatible(("multiple_scattering", "plate_stack"))
    with pytest.raises(ValueError, match="sphere_detection"):
        simulate(LeafBiochemistry(), [800.0], ("multiple_scattering", "plate_stack"))
    free = ("chlorophyll", "water", "scattering", "scattering_exponent", "g")
    assert fitted_fields(free, base + ("plate_stack",)) == ("chlorophyll", "water")
    assert fitted_fields(free, base + ("surface",)) == free


def test_adding_doubling_table_nodes_are_stored_and_give_the_same_table(tmp_path, monkeypatch):
    from harness.physics import slab_table

    monkeypatch.setenv("POVLEAF_CACHE", str(tmp_path))
    table = AddingDoublingTable(n_tau=6, n_albedo=5, quad_pts=8)
    slab_table._table.cache_clear()
    solved = table(RANDOM)
    (stored,) = (tmp_path / "adding-doubling").glob("g0.500000_6x5_q8_iad*.npy")
    slab_table._table.cache_clear()  # a new process: the node values come from the file
    read = table(RANDOM)
    slab_table._table.cache_clear()
    for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
        np.testing.assert_array_equal(getattr(read, name), getattr(solved, name))
