"""harness.api.run_leaf: prosail's conventions, a realistic leaf by default, checked against PROSPECT-D.

PROSPECT-D (plates) and the slab are different models of a leaf, so the
comparison asserts what both must show, with bounds from the differences
measured here (adding-doubling engine, 400-2500 nm at 1 nm, 2026-12-15).
"""

import numpy as np
import prosail
import pytest

from harness.api import DEFAULT_WAVELENGTHS_NM, REALISTIC_EFFECTS, run_leaf
from harness.loop.effects import simulate
from harness.model.biochemistry import LeafBiochemistry

#: The leaf of the README's example: run_prospect(n, 40, 8, 0, 0.012, 0.005).
LEAF = (40.0, 8.0, 0.0, 0.012, 0.005)


@pytest.fixture(scope="module")
def default_leaf():
    return run_leaf(*LEAF, engine="adding-doubling")


@pytest.fixture(scope="module")
def prospect():
    """PROSPECT-D at n = 1.5, the n nearest the slab's default scattering depth 3 (run_leaf's table)."""
    return prosail.run_prospect(1.5, *LEAF, ant=0.0, prospect_version="D")


def _at(wl, values, nm):
    return float(values[np.flatnonzero(wl == nm)[0]])


def test_defaults_are_run_prospects_grid_and_the_realistic_effects(default_leaf):
    np.testing.assert_array_equal(default_leaf.wavelength_nm, DEFAULT_WAVELENGTHS_NM)
    assert default_leaf.wavelength_nm[0] == 400 and default_leaf.wavelength_nm[-1] == 2500
    assert default_leaf.effects == REALISTIC_EFFECTS
    assert default_leaf.effect_params["surface.alpha_deg"] == 40.0  # run_prospect's alpha
    assert not default_leaf.reflectance.flags.writeable
    wl, r, t = default_leaf.as_tuple()
    assert wl.shape == r.shape == t.shape == (2101,)


def test_positional_order_is_run_prospects_without_n():
    leaf = run_leaf(41.0, 9.0, 0.25, 0.013, 0.006, 1.5, wavelength_nm=[800], engine="adding-doubling").leaf
    assert (leaf.chlorophyll, leaf.carotenoids, leaf.brown, leaf.water, leaf.dry_matter, leaf.anthocyanins) == (
        41.0, 9.0, 0.25, 0.013, 0.006, 1.5)


def test_default_leaf_is_physical(default_leaf):
    wl, r, t = default_leaf.as_tuple()
    # energy: absorptance 1 - R - T >= 0.047 everywhere (measured minimum), never negative
    assert np.all(r > 0) and np.all(t > 0) and np.all(r + t <= 1.0)
    nir = (wl >= 800) & (wl <= 1100)
    assert 0.3 < r[nir].mean() < 0.6 and 0.3 < t[nir].mean() < 0.6  # measured 0.446, 0.501
    # chlorophyll absorbs red more than green: R(670)/R(550) measured 0.35 (PROSPECT-D 0.24)
    assert _at(wl, r, 670) < 0.5 * _at(wl, r, 550)
    # water bands: R(1450)/R(1300) measured 0.43 (PROSPECT-D 0.37), R(1940)/R(1800) 0.23 (0.12)
    assert _at(wl, r, 1450) < 0.6 * _at(wl, r, 1300)
    assert _at(wl, r, 1940) < 0.5 * _at(wl, r, 1800)


def test_single_scattering_is_what_the_effects_off_give():
    bare = run_leaf(*LEAF, effects=(), wavelength_nm=[800.0])
    same = simulate(LeafBiochemistry(anthocyanins=0.0), [800.0])
    assert bare.reflectance[0] == same.reflectance[0] and bare.transmittance[0] == same.transmittance[0]
    assert bare.reflectance[0] < 0.1  # the first order only: 0.046, where the realistic leaf has 0.45
    assert bare.engine == "single scattering"


def test_spectral_shape_follows_prospect_d(default_leaf, prospect):
    wl, r, t = default_leaf.as_tuple()
    pw, pr, pt = (np.asarray(a) for a in prospect)
    np.testing.assert_array_equal(wl, pw)
    # the same absorbers on the same coefficients: the spectra correlate (measured R 0.9972, T 0.9979) ...
    assert np.corrcoef(r, pr)[0, 1] > 0.995 and np.corrcoef(t, pt)[0, 1] > 0.995
    # ... and differ by a model's worth (measured RMSE R 0.029, T 0.011; largest beyond 2200 nm)
    assert np.sqrt(np.mean((r - pr) ** 2)) < 0.035 and np.sqrt(np.mean((t - pt) ** 2)) < 0.015
    # the NIR plateau (measured dR -0.009, dT +0.010 at scattering 3 against n 1.5)
    nir = (wl >= 800) & (wl <= 1100)
    assert abs(r[nir].mean() - pr[nir].mean()) < 0.015 and abs(t[nir].mean() - pt[nir].mean()) < 0.015
    # the absorption minima at the same wavelengths (measured: 676/677, 1448/1448, 1928/1928 nm)
    for lo, hi in ((600, 700), (1350, 1550), (1850, 2050)):
        band = (wl >= lo) & (wl <= hi)
        assert abs(wl[band][np.argmin(r[band])] - pw[band][np.argmin(pr[band])]) <= 2.0


@pytest.mark.parametrize("n, scattering", [(1.0, 1.6), (1.2, 2.2), (1.5, 3.2), (1.6, 3.55), (2.0, 5.1),
                                           (2.5, 7.2), (3.0, 9.3)])
def test_docstring_table_of_n_and_scattering(n, scattering):
    # the table in run_leaf's docstring; measured |dR| <= 0.0015 (the scattering's rounding), |dT| <= 0.0104 (n 1)
    wl = np.arange(800.0, 1101.0)
    slab = run_leaf(*LEAF, scattering=scattering, wavelength_nm=wl, engine="adding-doubling")
    _, pr, pt = (np.asarray(a)[400:701] for a in prosail.run_prospect(n, *LEAF, ant=0.0))
    assert abs(slab.reflectance.mean() - pr.mean()) < 0.002
    assert abs(slab.transmittance.mean() - pt.mean()) < 0.011


@pytest.mark.parametrize("kwargs, message", [
    ({"cab": -1.0}, r"^cab = -1.0 is outside its range \[0, 150\] ug/cm2"),
    ({"cw": float("nan")}, r"^cw = nan is outside"),
    ({"cm": "heavy"}, r"^cm must be a number, got 'heavy'"),
    ({"ant": True}, r"^ant must be a number"),
    ({"g": 1.0}, r"^g = 1.0 is outside its range \[0, 0.95\]"),
    ({"scattering": 0.0}, r"^scattering = 0.0 is outside"),
    ({"wavelength_nm": [350.0, 800.0]}, r"^wavelength_nm must be .* in 400-2500 nm"),
    ({"wavelength_nm": [[800.0]]}, r"^wavelength_nm must be a non-empty 1-D"),
    ({"engine": "mitsuba"}, r"^engine must be one of"),
    ({"effects": ("multiple_scattering", "fluorescence")}, r"unknown effect 'fluorescence'"),
    ({"effect_params": {"bandpass.fwhm_nm": 3.0}}, r"belongs to no switched-on effect"),
])
def test_bad_input_is_a_clear_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        run_leaf(**{"engine": "adding-doubling", **kwargs})


@pytest.mark.requires_povray
@pytest.mark.slow  # 158 s on 2 cores from an empty render cache (the table's 192 renders), 1 s from a full one
def test_povray_engine_agrees_with_adding_doubling(default_leaf):
    rendered = run_leaf(*LEAF)
    assert rendered.engine == "povray"
    # bounds: the rendered table's slabs against adding-doubling (README: 0.0039 in R, 0.0018 in T);
    # measured on this leaf 0.0007 in R and in T
    assert np.abs(rendered.reflectance - default_leaf.reflectance).max() < 0.0039
    assert np.abs(rendered.transmittance - default_leaf.transmittance).max() < 0.0018


def test_docstring_example_prints_what_it_says():
    import doctest

    import harness.api

    result = doctest.testmod(harness.api)
    assert result.attempted >= 3 and result.failed == 0
