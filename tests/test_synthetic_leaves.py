"""Synthetic leaves from engines other than the fit model: each engine against an independent check."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import prosail
import pytest

from harness.model.biochemistry import LeafBiochemistry, absorption_depth
from harness.model.prospect_coefficients import read_prospect_d
from harness.physics.adding_doubling import index_matched_fluxes
from harness.validate.synthetic_leaves import (
    ENGINE_GRID_NM,
    ENGINES,
    IN_LIBRARY_EFFECTS,
    OUT_OF_LIBRARY_EFFECTS,
    Instrument,
    draw_leaf,
    engine_spectrum,
    gaussian_bandpass,
    iadpython_leaf,
    iadpython_slab,
    instrument_signal,
    make_case,
    observe,
    suite,
)

NOISELESS_1NM = Instrument(step_nm=1.0, stop_nm=2500.0, noise_sigma=0.0)


# --------------------------------------------------------------------------- iadpython engine


def test_iadpython_without_boundaries_equals_the_index_matched_slab():
    # iadpython's own quadrature and redistribution against the harness's corrected
    # solver; 16 points, where iadpython's Radau rule is exact to 1e-11 (measured
    # difference 6e-11)
    tau_a = np.array([0.01, 0.3, 2.0, 12.0])
    tau_s, g = 4.0, 0.7
    r, t = iadpython_slab(tau_a, tau_s, g, n=1.0, quad_pts=16)
    reference = index_matched_fluxes(g, tau_a + tau_s, tau_s / (tau_a + tau_s), quad_pts=16)
    np.testing.assert_allclose(r, reference[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(t, reference[:, 1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("n", [1.35, 1.5])
def test_iadpython_absorbing_plate_is_the_fresnel_plate(n):
    # no scattering: multiple reflections between two Fresnel faces at normal incidence;
    # UR1 holds the specular reflection and UT1 the unscattered beam (measured, n 1.35-1.55,
    # tau 0-10: R within 1.5e-8, T within 4.3e-7, the doubling's own direct beam)
    tau = np.array([0.0, 0.1, 1.0, 3.0])
    r, t = iadpython_slab(tau, 0.0, 0.0, n=n)
    rf = ((n - 1) / (n + 1)) ** 2
    e = np.exp(-tau)
    denominator = 1 - rf**2 * e**2
    np.testing.assert_allclose(r, rf + (1 - rf) ** 2 * rf * e**2 / denominator, rtol=0, atol=5e-8)
    np.testing.assert_allclose(t, (1 - rf) ** 2 * e / denominator, rtol=0, atol=1e-6)
    assert r[0] == pytest.approx(2 * rf / (1 + rf), abs=5e-8)


def test_iadpython_conserves_energy_without_absorption():
    r, t = iadpython_slab([0.0], 5.0, 0.8, n=1.45)
    assert r[0] + t[0] == pytest.approx(1.0, abs=1e-9)  # measured 6e-11
    assert 0.2 < r[0] < 0.8


def test_iadpython_refuses_quadratures_whose_radau_rule_is_wrong():
    with pytest.raises(ValueError, match="quad_pts"):
        iadpython_slab([0.1], 3.0, 0.5, n=1.0, quad_pts=32)
    with pytest.raises(ValueError, match="quad_pts"):
        iadpython_slab([0.1], 3.0, 0.5, n=1.4, quad_pts=64)
    with pytest.raises(ValueError):
        iadpython_slab([-0.1], 3.0, 0.5, n=1.4)


def test_iadpython_leaf_table_matches_the_exact_solution():
    # the most absorbing corner of the draw ranges (tau_a 0.03-10); the table of 64
    # exact solutions is within 6e-8 in R and 2e-7 in T there (measured)
    truth = dict(chlorophyll=80.0, carotenoids=18.0, anthocyanins=3.0, brown=0.6, water=0.03,
                 dry_matter=0.012, scattering=5.0, g=0.85, n=1.45)
    wl, r, t = iadpython_leaf(truth)
    np.testing.assert_array_equal(wl, ENGINE_GRID_NM)
    pick = np.arange(0, wl.size, 97)
    tau_a = absorption_depth(LeafBiochemistry(**{k: truth[k] for k in
                                                 ("chlorophyll", "carotenoids", "anthocyanins",
                                                  "brown", "water", "dry_matter")}),
                             read_prospect_d())[pick]
    r_exact, t_exact = iadpython_slab(tau_a, 5.0, 0.85, 1.45)
    np.testing.assert_allclose(r[pick], r_exact, rtol=0, atol=1e-6)
    np.testing.assert_allclose(t[pick], t_exact, rtol=0, atol=1e-6)


# --------------------------------------------------------------------------- PROSPECT engines


@pytest.mark.parametrize("engine, version", [("prospect-d", "D"), ("prospect-5", "5")])
def test_prospect_case_is_prosail_itself(engine, version):
    truth = draw_leaf(engine, np.random.default_rng(7))
    case = make_case("leaf", engine, truth, NOISELESS_1NM, seed=1)
    wl, r, t = prosail.run_prospect(truth["N"], truth["chlorophyll"], truth["carotenoids"], truth["brown"],
                                    truth["water"], truth["dry_matter"], ant=truth["anthocyanins"],
                                    prospect_version=version)
    np.testing.assert_array_equal(case.wavelength_nm, wl)
    np.testing.assert_array_equal(case.reflectance, r)
    np.testing.assert_array_equal(case.transmittance, t)
    coarse = make_case("leaf", engine, truth, Instrument(noise_sigma=0.0), seed=1)
    np.testing.assert_array_equal(coarse.reflectance, r[(wl <= 2450) & ((wl - 400) % 5 == 0)])


def test_engines_differ_from_each_other_for_the_same_concentrations():
    truth = draw_leaf("iadpython", np.random.default_rng(3))
    spectra = [engine_spectrum(e, {**truth, "N": 1.6})[1] for e in ENGINES]
    for a, b in ((0, 1), (1, 2)):
        assert np.abs(spectra[a] - spectra[b]).max() > 0.01


# --------------------------------------------------------------------------- instrument


def test_bandpass_of_a_constant_is_the_constant_up_to_the_ends():
    grid = ENGINE_GRID_NM
    centres = np.array([400.0, 403.3, 1000.0, 2497.5, 2500.0])
    np.testing.assert_allclose(gaussian_bandpass(grid, np.full(grid.size, 0.37), centres, 15.0), 0.37,
                               rtol=1e-14)


def test_bandpass_keeps_a_straight_line_and_shifts_it_by_the_offset():
    grid = ENGINE_GRID_NM
    line = 0.1 + 2e-4 * (grid - 400)
    centres = np.array([600.0, 1234.5, 2000.25])
    # the kernel cut at 5 sigma off a fractional centre moves its mean by ~4e-6 nm (8e-10 here)
    np.testing.assert_allclose(gaussian_bandpass(grid, line, centres, 9.0), 0.1 + 2e-4 * (centres - 400),
                               rtol=0, atol=1e-8)
    instrument = Instrument(offset_nm=-2.5, noise_sigma=0.0)
    seen = observe(instrument, grid, line, line, np.random.default_rng(0))
    wl = seen["wavelength_nm"]
    inner = wl > 405
    np.testing.assert_allclose(seen["reflectance"][inner], 0.1 + 2e-4 * (wl[inner] - 2.5 - 400), atol=1e-12)
    assert instrument.effects == ("offset",) and instrument.in_library


@pytest.mark.parametrize("fwhm", [5.0, 12.0])
def test_bandpass_has_the_stated_width(fwhm):
    grid = ENGINE_GRID_NM
    spike = np.zeros(grid.size)
    spike[grid == 1500] = 1.0
    centres = np.arange(1470.0, 1530.0, 0.01)
    response = gaussian_bandpass(grid, spike, centres, fwhm)
    above = centres[response >= response.max() / 2]
    assert above[-1] - above[0] == pytest.approx(fwhm, abs=0.03)


def test_effects_and_library_membership():
    assert Instrument().effects == () and Instrument().in_library
    both = Instrument(fwhm_nm=8.0, offset_nm=1.5)
    assert both.effects == ("bandpass", "offset") and both.in_library
    mixed = Instrument(fwhm_nm=8.0, stray_transmittance=0.01)
    assert set(mixed.effects) == {"bandpass", "stray_light"} and not mixed.in_library
    assert Instrument(reflectance_gain=0.95).effects == ("gain",)
    assert set(IN_LIBRARY_EFFECTS).isdisjoint(OUT_OF_LIBRARY_EFFECTS)
    for bad in ({"fwhm_nm": -1.0}, {"step_nm": 0.0}, {"stop_nm": 2600.0}, {"noise_sigma": float("nan")}):
        with pytest.raises(ValueError):
            Instrument(**bad)


def test_gain_and_stray_light_act_as_stated():
    grid = ENGINE_GRID_NM
    r, t = np.full(grid.size, 0.4), np.full(grid.size, 0.3)
    seen = observe(Instrument(reflectance_gain=0.95, stray_reflectance=0.01, stray_transmittance=0.02,
                              noise_sigma=0.0), grid, r, t, np.random.default_rng(0))
    np.testing.assert_allclose(seen["reflectance"], 0.4 * 0.95 + 0.01, rtol=1e-14)
    np.testing.assert_allclose(seen["transmittance"], 0.3 + 0.02, rtol=1e-14)


def test_instrument_signal_is_the_offsets_chi2_on_a_straight_line():
    # an offset d on a line of slope a moves every point by a d: chi^2 = 2 n (a d / sigma)^2 over R and T
    grid = ENGINE_GRID_NM
    line = 0.1 + 2e-4 * (grid - 400)
    instrument = Instrument(offset_nm=-2.5, start_nm=450.0, stop_nm=2400.0, noise_sigma=0.002)
    n = instrument.wavelength_nm.size
    assert instrument_signal(instrument, grid, line, line) == pytest.approx(2 * n * (2e-4 * 2.5 / 0.002) ** 2,
                                                                           rel=1e-9)
    # a bandpass leaves a line as it is; nothing in-library, nothing to see; out-of-library effects kept
    assert instrument_signal(Instrument(fwhm_nm=10.0, start_nm=450.0, stop_nm=2400.0), grid, line, line) \
        == pytest.approx(0.0, abs=1e-12)
    assert instrument_signal(Instrument(reflectance_gain=0.9, stray_reflectance=0.01), grid, line, line) == 0.0
    gained = instrument.replace(reflectance_gain=0.5)
    assert instrument_signal(gained, grid, line, line) == pytest.approx(
        n * (2e-4 * 2.5 / 0.002) ** 2 * (1 + 0.25), rel=1e-9)


def test_cases_carry_their_instrument_signal():
    grid, r, t = engine_spectrum("prospect-d", draw_leaf("prospect-d", np.random.default_rng(4)))
    instrument = Instrument(fwhm_nm=9.0, reflectance_gain=0.95)
    case = make_case("x", "prospect-d", draw_leaf("prospect-d", np.random.default_rng(4)), instrument, 7)
    assert case.instrument_signal == pytest.approx(instrument_signal(instrument, grid, r, t), rel=1e-12)
    assert case.instrument_signal > 0
    assert make_case("y", "prospect-d", draw_leaf("prospect-d", np.random.default_rng(4)), Instrument(), 7) \
        .instrument_signal == 0.0


@pytest.mark.parametrize("correlated", [0.0, 0.002])
def test_noise_has_the_stated_sigma(correlated):
    grid = ENGINE_GRID_NM
    instrument = Instrument(step_nm=1.0, stop_nm=2500.0, noise_sigma=0.001, correlated_sigma=correlated,
                            correlation_nm=10.0)
    flat = np.full(grid.size, 0.5)
    draws = []
    for seed in range(20):
        seen = observe(instrument, grid, flat, flat, np.random.default_rng(seed))
        draws.append(seen["reflectance"] - seen["noiseless_reflectance"])
        draws.append(seen["transmittance"] - seen["noiseless_transmittance"])
    noise = np.array(draws)
    stated = math.hypot(0.001, correlated)
    np.testing.assert_allclose(seen["noise_sigma"], stated)
    # independent values: 40 x 2051 white; the correlated part (Gaussian kernel of 10
    # samples, autocorrelation exp(-k^2 / 400)) has about 2 sqrt(pi) 10 = 35 samples each
    independent = noise.size / (1.0 if not correlated else 2 * math.sqrt(math.pi) * 10.0)
    assert noise.std() == pytest.approx(stated, rel=4 / math.sqrt(2 * independent))
    assert abs(noise.mean()) < 4 * stated / math.sqrt(independent)
    lag1 = np.mean(noise[:, 1:] * noise[:, :-1]) / noise.var()
    expected = correlated**2 * math.exp(-1 / 400) / stated**2  # 0.80 or 0
    assert lag1 == pytest.approx(expected, abs=0.05)


# --------------------------------------------------------------------------- the suite


def test_suite_counts_and_twins():
    cases = suite(seed=3, engines=("prospect-d", "prospect-5"))  # the default counts, fast engines
    assert len(cases) >= 100
    assert len({c.name for c in cases}) == len(cases)
    nulls = [c for c in cases if c.is_null]
    assert len(nulls) >= 30
    assert sum(c.in_library and not c.is_null for c in cases) >= 30
    assert sum(not c.in_library for c in cases) >= 30
    effects = Counter(e for c in cases for e in c.effects)
    assert set(effects) == IN_LIBRARY_EFFECTS | OUT_OF_LIBRARY_EFFECTS
    by_leaf = {}
    for c in cases:
        by_leaf.setdefault(c.leaf, []).append(c)
    twins = [pair for pair in by_leaf.values() if len(pair) == 2]
    assert len(twins) == len(nulls)
    for null, other in twins:
        assert null.is_null and not other.is_null and dict(null.truth) == dict(other.truth)
        # the same noise: the twins differ by the effect alone
        np.testing.assert_allclose(other.reflectance - null.reflectance,
                                   other.noiseless_reflectance - null.noiseless_reflectance, atol=1e-15)
    fwhm = [c.effect_parameters["fwhm_nm"] for c in cases if "bandpass" in c.effects]
    offsets = [abs(c.effect_parameters["offset_nm"]) for c in cases if "offset" in c.effects]
    stray = [v for c in cases if "stray_light" in c.effects for v in c.effect_parameters.values() if v]
    assert 5 <= min(fwhm) and max(fwhm) <= 15 and 1 <= min(offsets) and max(offsets) <= 4
    assert 0.005 <= min(stray) and max(stray) <= 0.02


def test_suite_is_deterministic_over_all_engines():
    kwargs = dict(n_null=3, n_in_library=3, n_out_of_library=3, steps_nm=(5.0, 10.0))
    first, again, other = suite(seed=11, **kwargs), suite(seed=11, **kwargs), suite(seed=12, **kwargs)
    assert {c.engine for c in first} == set(ENGINES)
    assert [c.name for c in first] == [c.name for c in again]
    for a, b in zip(first, again):
        assert dict(a.truth) == dict(b.truth) and a.instrument == b.instrument and a.seed == b.seed
        np.testing.assert_array_equal(a.reflectance, b.reflectance)
        np.testing.assert_array_equal(a.transmittance, b.transmittance)
        assert not a.reflectance.flags.writeable
    assert any(dict(a.truth) != dict(c.truth) for a, c in zip(first, other))
    assert {c.wavelength_nm[1] - c.wavelength_nm[0] for c in first} == {5.0, 10.0}
    for case in first:
        assert case.reflectance.shape == case.transmittance.shape == case.noise_sigma.shape
        assert np.all((case.noiseless_reflectance > 0) & (case.noiseless_transmittance >= 0))
