"""Slab engines and the effect library against exact limits and PROSPECT's own formulas."""

from __future__ import annotations

import os

import numpy as np
import pytest

from harness.model.biochemistry import LeafBiochemistry
from harness.loop.effects import (
    EFFECTS,
    AddingDoublingTable,
    Body,
    PovraySlabModel,
    SlabOptics,
    add_interfaces,
    add_layers,
    adding_doubling_optics,
    average_transmissivity,
    bandpass,
    simulate,
    single_scattering_optics,
)
from harness.model.params import LeafParams

RNG = np.random.default_rng(5)
TAU = np.exp(RNG.uniform(np.log(0.3), np.log(20.0), 40))
ALBEDO = RNG.uniform(0.0, 1.0, 40)
RANDOM = LeafParams(sigma_a=TAU * (1 - ALBEDO), sigma_s=TAU * ALBEDO, g=0.5)


def test_average_transmissivity_is_prospects():
    from prosail.prospect_d import calctav

    n = np.linspace(1.3, 1.6, 7)
    for alpha in (5.0, 40.0, 59.0, 90.0):
        np.testing.assert_allclose(average_transmissivity(alpha, n), calctav(alpha, n), rtol=1e-12)
    # normal incidence limit: 1 - ((n-1)/(n+1))^2
    assert average_transmissivity(1.0, 1.5) == pytest.approx(0.96, abs=1e-3)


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


def test_interfaces_reduce_to_prospects_plate():
    """A body that only transmits diffusely with transmissivity tau is Allen's plate."""
    from prosail.prospect_d import refl_trans_one_layer

    n = np.array([1.45, 1.5])
    tau = np.array([0.3, 0.8])
    zero = np.zeros(2)
    body = Body(r=zero, t_diffuse=tau, t_direct=zero, rd_top=zero, rd_bottom=zero, td=tau)
    r, t, _ = add_interfaces(body, n, 40.0)
    _, _, ra, ta, _ = refl_trans_one_layer(40.0, n, tau)
    np.testing.assert_allclose(r, ra, rtol=1e-12)
    np.testing.assert_allclose(t, ta, rtol=1e-12)


def test_interfaces_conserve_energy_without_absorption():
    p = LeafParams(sigma_a=0.0, sigma_s=[0.5, 2.0, 10.0], g=0.5)
    body = Body.from_slab(adding_doubling_optics(p))
    r, t, unscattered = add_interfaces(body, np.full(3, 1.45), 40.0)
    np.testing.assert_allclose(r + t, 1.0, atol=1e-4)
    assert np.all(unscattered <= t)


def test_two_layers_conserve_energy_and_equal_halves_are_close_to_one_slab():
    tab = AddingDoublingTable()
    whole = LeafParams(sigma_a=[0.0, 0.2, 2.0], sigma_s=[3.0, 3.0, 3.0], g=0.5)
    half = LeafParams(sigma_a=whole.sigma_a / 2, sigma_s=whole.sigma_s / 2, g=0.5)
    stacked = add_layers(Body.from_slab(tab(half)), Body.from_slab(tab(half)))
    one = tab(whole)
    assert stacked.r[0] + stacked.t_diffuse[0] + stacked.t_direct[0] == pytest.approx(1.0, abs=1e-4)
    # the two-stream assumption between the layers: measured 2026-12 1.1e-2 in R (tau_s 3, no absorption)
    assert np.abs(stacked.r - one.reflectance).max() < 0.015
    assert np.abs(stacked.t_diffuse + stacked.t_direct - one.transmittance).max() < 0.015
    # asymmetry: absorbers on top lower R seen from above, not the diffuse R from below
    top = LeafParams(sigma_a=[1.5], sigma_s=[1.5], g=0.5)
    low = LeafParams(sigma_a=[0.1], sigma_s=[1.5], g=0.5)
    asym = add_layers(Body.from_slab(tab(top)), Body.from_slab(tab(low)))
    assert asym.rd_top[0] < asym.rd_bottom[0]


def test_bandpass():
    grid = np.arange(400.0, 2501.0)
    line = 0.3 + 1e-4 * (grid - 400)
    wl = np.arange(500.0, 2400.0, 10.0)
    np.testing.assert_allclose(bandpass(line, grid, wl, 10.0, 0.0), np.interp(wl, grid, line), atol=1e-12)
    np.testing.assert_allclose(bandpass(line, grid, wl, 0.05, 3.0), np.interp(wl + 3.0, grid, line), atol=1e-12)
    peak = np.exp(-0.5 * ((grid - 1000) / 2.0) ** 2)
    smoothed = bandpass(peak, grid, grid, 10.0, 0.0)
    assert smoothed.max() < 0.5 and smoothed.sum() == pytest.approx(peak.sum(), rel=1e-6)


def test_simulate_switches():
    leaf = LeafBiochemistry()
    wl = np.arange(400.0, 2451.0, 10.0)
    plain = simulate(leaf, wl, ("multiple_scattering",))
    sphere = simulate(leaf, wl, ("multiple_scattering", "sphere_detection"))
    assert np.all(sphere.transmittance >= plain.transmittance)
    np.testing.assert_array_equal(sphere.reflectance, plain.reflectance)
    everything = simulate(leaf, wl, tuple(EFFECTS), {"surface.alpha_deg": 50.0, "bandpass.fwhm_nm": 8.0})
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


@pytest.mark.skipif(os.environ.get("POVLEAF_VERIFY_POVRAY") != "1",
                    reason="POV-Ray verification takes ~20 s per pair of slabs; set POVLEAF_VERIFY_POVRAY=1")
def test_povray_engine_agrees_with_adding_doubling(tmp_path):
    from harness.render.cache import RenderCache

    p = LeafParams(sigma_a=[0.05, 2.0], sigma_s=[3.0, 3.0], g=0.5)
    pov = PovraySlabModel(forward_kwargs={"cache": RenderCache(tmp_path)})(p)
    exact = adding_doubling_optics(p)
    assert isinstance(pov, SlabOptics)
    # measured 2026-12: 6e-4 in R, 5e-4 in T
    np.testing.assert_allclose(pov.reflectance, exact.reflectance, atol=2e-3)
    np.testing.assert_allclose(pov.transmittance, exact.transmittance, atol=2e-3)


def test_rendered_table_reads_its_nodes_like_the_adding_doubling_table():
    """RenderedSlabTable's lookup, fed adding-doubling values at its nodes (no renders), is the
    adding-doubling table's; it pickles with its node values only; another g is refused."""
    import pickle

    from harness.loop.effects import RenderedSlabTable, _iad_fluxes, _table_nodes

    log_tau, u = _table_nodes(48, 48)
    tt, uu = (a.ravel() for a in np.meshgrid(np.exp(log_tau), u, indexing="ij"))
    nodes = _iad_fluxes(0.5, tt, 1.0 - uu**2, 32)
    nodes[:, 1] -= np.exp(-tt)  # collimated T: the diffuse part, as forward() renders it
    table = RenderedSlabTable(0.5, nodes.reshape(48, 48, 4))
    got, want = table(RANDOM), AddingDoublingTable()(RANDOM)
    for name in ("reflectance", "transmittance", "diffuse_reflectance", "diffuse_transmittance"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), atol=1e-12)
    copy = pickle.loads(pickle.dumps(table))
    assert set(vars(copy)) == {"g", "nodes", "seconds"} and np.array_equal(copy(RANDOM).reflectance, got.reflectance)
    with pytest.raises(ValueError, match="g = 0.5"):
        table(LeafParams(sigma_a=1.0, sigma_s=1.0, g=0.3))
