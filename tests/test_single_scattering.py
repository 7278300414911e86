"""The first-order fluxes: the factorised quadrature against the integrals written out."""

import numpy as np
import pytest

from harness.model.params import LeafParams
from harness.physics.phase import azimuth_averaged_henyey_greenstein
from harness.physics.single_scattering import single_scattering_optics


def _written_out(tau, omega, g, n_mu=32):
    """R, T (normal) and R, T (diffuse) of the first order, each integrand evaluated on the full
    (slab, exit cosine, entrance cosine) grid, as the docstring's integrals read."""
    mu, weight, same, opposite = azimuth_averaged_henyey_greenstein(g, n_mu)
    mu0 = np.append(mu, 1.0)
    t, m, m0 = tau[:, None, None], mu[None, :, None], mu0[None, None, :]
    reflect = m / (m + m0) * -np.expm1(-t * (1.0 / m0 + 1.0 / m))
    close = np.abs(m - m0) < 1e-9
    trans = m * np.where(close, t * np.exp(-t / m0) / m0**2,
                         (np.exp(-t / m) - np.exp(-t / m0)) / np.where(close, 1.0, m - m0))
    r_mu0 = 2 * np.pi * np.einsum("i,kij,ij->kj", weight, reflect, opposite) * omega[:, None]
    t_mu0 = 2 * np.pi * np.einsum("i,kij,ij->kj", weight, trans, same) * omega[:, None]
    return r_mu0[:, -1], t_mu0[:, -1], 2 * r_mu0[:, :-1] @ (weight * mu), 2 * t_mu0[:, :-1] @ (weight * mu)


@pytest.mark.parametrize("g", [0.0, 0.5, 0.85, 0.95])
def test_factorised_quadrature_is_the_written_out_integrals(g):
    rng = np.random.default_rng(7)
    tau = np.exp(rng.uniform(np.log(1e-4), np.log(20.0), 300))
    omega = rng.uniform(0.0, 1.0, tau.size)
    optics = single_scattering_optics(LeafParams((1 - omega) * tau, omega * tau, g, 1.0))
    r, t, rd, td = _written_out(tau, omega, g)
    # the factorised T is a difference of O(1) sums: rounding leaves up to 3e-14 (measured at g 0.85)
    np.testing.assert_allclose(optics.reflectance, r, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(optics.diffuse_part_of_transmittance, t, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(optics.diffuse_reflectance, rd, rtol=1e-10, atol=1e-12)
    from scipy.special import expn
    np.testing.assert_allclose(optics.diffuse_transmittance - 2 * expn(3, tau), td, rtol=1e-10, atol=1e-12)


def test_thin_slab_scatters_in_proportion_to_its_depth():
    # tau -> 0: R(normal) -> 2 pi omega tau int pbar(-mu, 1) dmu, linear in tau
    omega = np.full(2, 0.7)
    tau = np.array([1e-6, 2e-6])
    r = single_scattering_optics(LeafParams((1 - omega) * tau, omega * tau, 0.5, 1.0)).reflectance
    assert r[1] / r[0] == pytest.approx(2.0, rel=1e-5)
