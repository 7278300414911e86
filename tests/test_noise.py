"""harness.loop.noise: replicate standard errors and the difference estimate of a spectrum's noise."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from harness.loop.noise import MAX_DIFFERENCE_STEP_NM, NOISE_FLOOR, difference_sigma, estimate_noise, \
    noise_from_replicates


def _leaf_like(wl):
    """A smooth leaf-like curve: a red edge and a water band (unitless)."""
    return 0.05 + 0.4 / (1 + np.exp(-(wl - 715.0) / 12.0)) - 0.15 * np.exp(-0.5 * ((wl - 1450.0) / 60.0) ** 2)


@pytest.mark.parametrize("sigma", [0.002, 0.005])
def test_difference_estimate_recovers_white_noise_at_1nm(sigma):
    wl = np.arange(400.0, 2451.0)
    rng = np.random.default_rng(3)
    y = _leaf_like(wl) + rng.normal(0.0, sigma, wl.size)
    # the MAD of 2049 second differences has a relative standard error of about 3%
    assert difference_sigma(y) == pytest.approx(sigma, rel=0.1)
    est = estimate_noise(wl, y, y)
    assert est.source == "differences"
    assert np.median(est.sigma_r) == pytest.approx(sigma, rel=0.1)


def test_smoothed_and_coarse_spectra_fall_back_to_the_floor():
    wl = np.arange(400.0, 2451.0)
    rng = np.random.default_rng(4)
    y = _leaf_like(wl) + rng.normal(0.0, 5e-4, wl.size)
    smoothed = gaussian_filter1d(y, 6.0 / 2.3548)  # a 6 nm FWHM bandpass hides the noise from differences
    assert difference_sigma(smoothed) < 0.5 * 5e-4
    est = estimate_noise(wl, smoothed, smoothed)
    np.testing.assert_array_equal(est.sigma_r, NOISE_FLOOR)
    coarse = wl[::5]
    assert np.median(np.diff(coarse)) > MAX_DIFFERENCE_STEP_NM
    est = estimate_noise(coarse, y[::5], y[::5])
    assert est.source == "floor" and (est.sigma_t == NOISE_FLOOR).all()


def test_replicate_standard_error():
    std = np.array([0.01, 0.02, np.nan])
    est = noise_from_replicates(std, 2 * std, 4, [4, 4, 4])
    np.testing.assert_allclose(est.sigma_r, [0.005, 0.01, np.nan])
    np.testing.assert_allclose(est.sigma_t, [0.01, 0.02, np.nan])
    assert est.source == "replicates"
    with pytest.raises(ValueError, match="at least 2"):
        noise_from_replicates(std, std, 1, 3)


def test_loop_input_takes_the_replicate_standard_errors_floored():
    from harness.io.spectra import Spectra
    from harness.loop.runner import LeafInput

    wl = np.array([400.0, 401.0, 402.0])
    sem = np.array([2e-3, 1e-5, np.nan])  # two replicates that agree by chance; a cell with one replicate
    spectra = Spectra(wl, np.full(3, 0.1), np.full(3, 0.05), "leaf", "x.csvy", {},
                      reflectance_std=sem * np.sqrt(5), transmittance_std=sem * np.sqrt(5),
                      reflectance_sem=sem, transmittance_sem=2 * sem, n_reflectance=5, n_transmittance=5)
    noise = LeafInput.from_spectra(spectra).noise()
    assert noise.source == "replicates"
    np.testing.assert_array_equal(noise.sigma_r, [2e-3, NOISE_FLOOR, NOISE_FLOOR])
    np.testing.assert_array_equal(noise.sigma_t, [4e-3, NOISE_FLOOR, NOISE_FLOOR])
    single = LeafInput("leaf", wl, np.full(3, 0.1), np.full(3, 0.05)).noise()
    assert single.source == "differences" and (single.sigma_r == NOISE_FLOOR).all()
