"""The phase function (harness.physics.phase): Henyey-Greenstein, its azimuth average,
delta-M truncation and the Legendre phase matrix, against direct integrals and iadpython."""

from __future__ import annotations

import iadpython
import numpy as np
import pytest
from numpy.polynomial import legendre
from scipy.integrate import quad

from harness.physics.phase import (
    azimuth_averaged_henyey_greenstein,
    delta_m_fraction,
    delta_m_moments,
    delta_m_scaling,
    henyey_greenstein,
    phase_matrix,
)
from harness.physics.quadrature import hemisphere_quadrature, radau_quadrature


@pytest.mark.parametrize("g", [-0.9, -0.3, 0.0, 0.5, 0.9])
def test_henyey_greenstein_is_normalised_with_mean_cosine_g(g):
    options = dict(epsabs=1e-13, epsrel=1e-12, limit=200)
    total = 2 * np.pi * quad(lambda c: henyey_greenstein(c, g), -1.0, 1.0, **options)[0]
    mean_cosine = 2 * np.pi * quad(lambda c: c * henyey_greenstein(c, g), -1.0, 1.0, **options)[0]
    assert total == pytest.approx(1.0, abs=1e-10)
    assert mean_cosine == pytest.approx(g, abs=1e-10)
    assert henyey_greenstein(0.3, 0.0) == pytest.approx(1.0 / (4.0 * np.pi), rel=1e-15)


@pytest.mark.parametrize("g", [-0.5, 0.0, 0.5])
def test_azimuth_average_is_normalised_and_exact_along_the_normal(g):
    mu, weight, same, opposite = azimuth_averaged_henyey_greenstein(g, 32)
    assert same.shape == opposite.shape == (32, 33)
    # every incident direction (the nodes and the normal) scatters all its light: measured 4.4e-16
    np.testing.assert_allclose(2 * np.pi * weight @ (same + opposite), 1.0, atol=1e-12)
    # from the normal the scattering angle is the direction itself: no azimuth dependence
    np.testing.assert_allclose(same[:, -1], henyey_greenstein(mu, g), rtol=1e-14)
    np.testing.assert_allclose(opposite[:, -1], henyey_greenstein(-mu, g), rtol=1e-14)


def test_azimuth_average_of_a_peaked_phase_function_within_its_quadrature_error():
    mu, weight, same, opposite = azimuth_averaged_henyey_greenstein(0.9, 32)
    # 32 Gauss nodes resolve g = 0.9 to 4.8e-4 of the scattered light (16 nodes: 3.7e-2)
    np.testing.assert_allclose(2 * np.pi * weight @ (same + opposite), 1.0, atol=1e-3)


@pytest.mark.parametrize("g", [-0.5, 0.0, 0.5, 0.9])
def test_phase_matrix_is_normalised_and_reciprocal(g):
    streams = 16
    mu, w = hemisphere_quadrature(streams)
    both = np.concatenate([mu, -mu])
    _, moments = delta_m_moments(g, 2 * streams)
    p = phase_matrix(moments, both, both)
    # (1/2) sum_j w_j p(mu_i, mu_j) over both hemispheres = 1: scattering conserves energy
    assert 0.5 * p @ np.concatenate([w, w]) == pytest.approx(np.ones(2 * streams), abs=1e-10)
    np.testing.assert_allclose(p, p.T, atol=1e-10)


def test_phase_matrix_matches_azimuth_averaged_henyey_greenstein_for_moderate_g():
    """Without truncation (f ~ 0 for g = 0.3 and 32 terms) the Legendre sum is HG itself."""
    g = 0.3
    f, moments = delta_m_moments(g, 32)
    assert f < 1e-16
    mu_out, mu_in = np.array([0.9, -0.4]), np.array([0.2, 0.7])
    phi, w_phi = legendre.leggauss(200)
    phi = np.pi * (phi + 1)
    w_phi = w_phi / 2
    for a in mu_out:
        for b in mu_in:
            cos = a * b + np.sqrt(1 - a * a) * np.sqrt(1 - b * b) * np.cos(phi)
            expected = 4 * np.pi * np.sum(w_phi * henyey_greenstein(cos, g))
            assert phase_matrix(moments, [a], [b])[0, 0] == pytest.approx(expected, rel=1e-9)


def test_delta_m_keeps_the_first_moments_of_the_full_phase_function():
    g, n_terms = 0.9, 16
    f, moments = delta_m_moments(g, n_terms)
    assert f == delta_m_fraction(g, n_terms) == pytest.approx(g**16, rel=1e-15)
    # the delta (moment f for every l) plus the rest restores g**l
    np.testing.assert_allclose(f + (1 - f) * moments, g ** np.arange(16), rtol=1e-12)
    # no forward peak to take where the remainder is a backward one
    assert delta_m_fraction(-0.5, n_terms) == delta_m_fraction(0.0, n_terms) == 0.0
    np.testing.assert_array_equal(delta_m_moments(-0.5, 4)[1], (-0.5) ** np.arange(4))


def test_delta_m_scaling_keeps_absorption_and_moves_the_peak_out_of_scattering():
    albedo, tau, f = np.array([0.0, 0.5, 0.99, 1.0]), np.array([0.1, 2.0, 5.0, 20.0]), 0.3
    scaled_albedo, scaled_tau = delta_m_scaling(albedo, tau, f)
    np.testing.assert_allclose((1 - scaled_albedo) * scaled_tau, (1 - albedo) * tau, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(scaled_albedo * scaled_tau, albedo * (1 - f) * tau, rtol=1e-14)
    assert delta_m_scaling(0.7, 3.0, 0.0) == (0.7, 3.0)


@pytest.mark.parametrize("g", [0.0, 0.3, 0.8])
def test_redistribution_is_iadpythons_for_forward_scattering(g):
    sample = iadpython.Sample(a=0.5, b=1.0, g=g, quad_pts=16)
    nu, weight = radau_quadrature(16)
    sample.nu, sample.twonuw = nu, 2 * nu * weight
    hp, hm = iadpython.hg_legendre(sample)
    moments = delta_m_moments(g, 16)[1]
    np.testing.assert_allclose(phase_matrix(moments, nu, nu), hp, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(phase_matrix(moments, nu, -nu), hm, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("g", [-0.9, -0.3, 0.0, 0.5, 0.9])
def test_redistribution_is_normalised_with_the_right_mean_cosine(g):
    n = 32
    nu, weight = radau_quadrature(n)
    f, moments = delta_m_moments(g, n)
    hp, hm = phase_matrix(moments, nu, nu), phase_matrix(moments, nu, -nu)
    # (1/2) int_{-1}^{1} h(nu_i, mu') dmu' = 1 for every incident direction
    np.testing.assert_allclose(0.5 * (hp + hm) @ weight, 1.0, atol=1e-12)
    # mean cosine from the normal: g itself, less the delta-M peak for g > 0
    mean_cosine = 0.5 * np.sum(weight * nu * (hp[-1] - hm[-1]))
    assert mean_cosine == pytest.approx((g - f) / (1 - f), abs=1e-12)
    assert (f > 0) == (g > 0)
