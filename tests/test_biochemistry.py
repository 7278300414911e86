"""PROSPECT-D coefficient reader, the constrained leaf model, and a fit of one ANGERS leaf."""

from __future__ import annotations

import numpy as np
import pytest

from harness.model.biochemistry import (
    BOUNDS,
    LeafBiochemistry,
    absorption_depth,
    angers_truth,
    leaf_params,
    scattering_depth,
    slab_from_depths,
)
from harness.model.params import MAX_OPTICAL_THICKNESS
from harness.model.prospect_coefficients import (CONSTITUENTS, blend, format_table, on_finer_grid,
                                                 parse_prospect5_table, parse_table, read_prospect_5,
                                                 read_prospect_d, table_path)


def test_table_is_prosails_own():
    import prosail

    table = read_prospect_d()
    lib = prosail.spectral_lib.prospectd
    assert table.wavelength_nm[0] == 400 and table.wavelength_nm[-1] == 2500
    assert np.all(np.diff(table.wavelength_nm) == 1)
    np.testing.assert_array_equal(table.refractive_index, lib.nr)
    for name, ours in zip(CONSTITUENTS, (lib.kab, lib.kcar, lib.kant, lib.kbrown, lib.kw, lib.km)):
        np.testing.assert_array_equal(table.specific[name], ours)
    assert table.source == table_path()
    assert not table.wavelength_nm.flags.writeable


def test_prospect5_table_is_prosails_own():
    import prosail

    table = read_prospect_5()
    lib = prosail.spectral_lib.prospect5
    np.testing.assert_array_equal(table.wavelength_nm, read_prospect_d().wavelength_nm)
    np.testing.assert_array_equal(table.refractive_index, lib.nr)
    for name, ours in zip(("chlorophyll", "carotenoids", "brown", "water", "dry_matter"),
                          (lib.kab, lib.kcar, lib.kbrown, lib.kw, lib.km)):
        np.testing.assert_array_equal(table.specific[name], ours)
    assert not table.specific["anthocyanins"].any()  # PROSPECT-5 has none


def test_parse_prospect5_table_refuses_bad_rows():
    row = "1.5 0.1 0.1 0 0.001 10\n"
    with pytest.raises(ValueError, match="6 columns"):
        parse_prospect5_table("1.5 0.1 0.1 0 0.001\n")
    with pytest.raises(ValueError, match="one per nm"):
        parse_prospect5_table(row * 2100)
    with pytest.raises(ValueError, match="below 1"):
        parse_prospect5_table(row * 2100 + "0.9 0.1 0.1 0 0.001 10\n")
    assert parse_prospect5_table(row * 2101).wavelength_nm[-1] == 2500.0


def test_blend_is_linear_between_the_two_calibrations():
    d, five = read_prospect_d(), read_prospect_5()
    assert blend(d, five, 0.0) is d
    whole = blend(d, five, 1.0)
    np.testing.assert_array_equal(whole.refractive_index, five.refractive_index)
    np.testing.assert_array_equal(whole.specific["chlorophyll"], five.specific["chlorophyll"])
    np.testing.assert_array_equal(whole.specific["anthocyanins"], d.specific["anthocyanins"])  # kept
    quarter = blend(d, five, 0.25)
    np.testing.assert_allclose(quarter.specific["chlorophyll"],
                               0.75 * d.specific["chlorophyll"] + 0.25 * five.specific["chlorophyll"], rtol=1e-12)
    # another grid: the other table is read at the base's wavelengths
    coarse = blend(d.at([450.0, 680.5]), five, 1.0)
    np.testing.assert_allclose(coarse.refractive_index, five.at([450.0, 680.5]).refractive_index, rtol=1e-12)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="weight"):
            blend(d, five, bad)


def test_table_values_have_their_physical_shape():
    table = read_prospect_d()
    wl = table.wavelength_nm
    kab = table.specific["chlorophyll"]
    # chlorophyll absorbs in the blue and red, not in the near infrared
    assert kab[(wl > 660) & (wl < 690)].max() > 10 * kab[(wl > 800) & (wl < 1000)].max()
    # water: the 1450 and 1940 nm bands, 1/cm
    kw = table.specific["water"]
    assert kw[wl == 1940][0] > 50 and kw[wl == 1450][0] > 10 and kw[wl == 800][0] < 0.1
    assert np.all((table.refractive_index > 1.2) & (table.refractive_index < 1.6))


def test_parse_table_refuses_bad_rows():
    with pytest.raises(ValueError, match="8 columns"):
        parse_table("# c\n400 1.5 0 0 0 0 0\n")
    with pytest.raises(ValueError, match="increasing"):
        parse_table("401 1.5 0 0 0 0 0 0\n400 1.5 0 0 0 0 0 0\n")
    with pytest.raises(ValueError, match="no data"):
        parse_table("# only comments\n")


def test_interpolated_table():
    table = read_prospect_d().at([400.5, 700, 2450])
    full = read_prospect_d()
    assert table.specific["water"][1] == full.specific["water"][300]
    with pytest.raises(ValueError):
        read_prospect_d().at([399])


def test_coarse_table_on_finer_grid_keeps_the_base_columns_it_repeats():
    """A 10 nm table written to text, with one column changed: read back on the 1 nm grid, the
    unchanged columns are the base's own at every nm, the changed one interpolated between rows."""
    base = read_prospect_d()
    rows = base.at(np.arange(400.0, 2451.0, 10.0))
    water = rows.specific["water"] * np.linspace(0.8, 1.2, rows.wavelength_nm.size)
    changed = type(rows)(rows.wavelength_nm, rows.refractive_index,
                         {**rows.specific, "water": water}, "test")
    coarse = parse_table(format_table(changed))  # 7 significant digits, as a shipped table
    fine = on_finer_grid(coarse, base)
    np.testing.assert_array_equal(fine.wavelength_nm, np.arange(400.0, 2451.0))  # the coarse table's range
    inside = base.wavelength_nm <= 2450
    for name in ("chlorophyll", "carotenoids", "dry_matter"):
        np.testing.assert_array_equal(fine.specific[name], base.specific[name][inside])
    np.testing.assert_array_equal(fine.refractive_index, base.refractive_index[inside])
    np.testing.assert_allclose(fine.specific["water"], np.interp(fine.wavelength_nm, coarse.wavelength_nm, water),
                               rtol=1e-6)
    # between rows a linear read of the pigments differs from PROSPECT-D's own K (what this avoids)
    linear = coarse.at(fine.wavelength_nm).specific["chlorophyll"]
    assert np.max(np.abs(linear / np.maximum(fine.specific["chlorophyll"], 1e-9) - 1)[fine.wavelength_nm < 750]) > 0.05


def test_absorption_is_linear_in_concentrations():
    table = read_prospect_d()
    a = LeafBiochemistry(chlorophyll=10, carotenoids=0, anthocyanins=0, water=0, dry_matter=0)
    b = a.replace(chlorophyll=20)
    np.testing.assert_allclose(absorption_depth(b, table), 2 * absorption_depth(a, table))
    only_water = LeafBiochemistry(chlorophyll=0, carotenoids=0, anthocyanins=0, water=0.01, dry_matter=0)
    np.testing.assert_allclose(absorption_depth(only_water, table), 0.01 * table.specific["water"])


def test_scattering_power_law():
    leaf = LeafBiochemistry(scattering=2.0, scattering_exponent=1.0)
    np.testing.assert_allclose(scattering_depth(leaf, [400, 800, 1600]), [4.0, 2.0, 1.0])
    assert np.all(scattering_depth(leaf.replace(scattering_exponent=0.0), [400, 2000]) == 2.0)


def test_bounds_are_enforced():
    with pytest.raises(ValueError, match="chlorophyll"):
        LeafBiochemistry(chlorophyll=-1)
    with pytest.raises(ValueError, match="finite"):
        LeafBiochemistry(water=float("nan"))
    assert set(BOUNDS) == set(LeafBiochemistry().as_dict())


def test_leaf_params_are_optical_depths_whatever_the_thickness():
    leaf = LeafBiochemistry()
    thin, thick = leaf_params(leaf), leaf_params(leaf.replace(thickness=7.0))
    np.testing.assert_allclose(thin.absorption_depth, thick.absorption_depth)
    np.testing.assert_allclose(thin.scattering_depth, thick.scattering_depth)
    assert len(thin) == 2101


def test_thick_slabs_are_capped_keeping_albedo():
    p = slab_from_depths(np.array([1.0, 30.0]), np.array([2.0, 3.0]), g=0.5)
    assert p.optical_thickness[1] == pytest.approx(MAX_OPTICAL_THICKNESS)
    assert p.sigma_s[1] / (p.sigma_a[1] + p.sigma_s[1]) == pytest.approx(3.0 / 33.0)
    assert p.optical_thickness[0] == pytest.approx(3.0)


def test_fit_recovers_a_synthetic_leaf():
    """Self-consistency: a leaf simulated with the fitting engine is found again."""
    from harness.loop.closed_loop import fit_leaf
    from harness.loop.effects import simulate

    truth = LeafBiochemistry(chlorophyll=45, carotenoids=9, anthocyanins=1.0, water=0.015,
                             dry_matter=0.006, scattering=2.5, scattering_exponent=0.3)
    wl = np.arange(400.0, 2451.0, 5.0)
    effects = ("multiple_scattering", "sphere_detection", "surface")
    sim = simulate(truth, wl, effects, {"surface.alpha_deg": 40.0})
    fit = fit_leaf(wl, sim.reflectance, sim.transmittance, effects)
    assert fit.rmse_r < 1e-4 and fit.rmse_t < 1e-4
    assert fit.leaf.chlorophyll == pytest.approx(45, rel=0.02)
    assert fit.leaf.water == pytest.approx(0.015, rel=0.02)
    assert fit.leaf.dry_matter == pytest.approx(0.006, rel=0.05)


@pytest.mark.requires_angers
def test_fit_of_one_angers_leaf(angers_dir):
    from harness.loop.closed_loop import fit_leaf
    from harness.io.spectra import read_angers

    (leaf,) = read_angers(angers_dir, ["an03r0001"])
    truth = angers_truth(leaf.metadata)
    fit = fit_leaf(leaf.wavelength_nm, leaf.reflectance, leaf.transmittance,
                   ("multiple_scattering", "sphere_detection", "surface", "two_layer"))
    # measured: RMSE R 0.010, T 0.017; Cab 15.8 vs 12.5, EWT 0.0127 vs 0.0122
    assert fit.rmse_r < 0.015 and fit.rmse_t < 0.025
    assert abs(fit.leaf.chlorophyll - truth["chlorophyll"]) < 8
    assert abs(fit.leaf.water - truth["water"]) < 0.003
