"""Closed-form single scattering of a homogeneous slab: the test oracle.

Geometry (the HyperBlend measurement set-up, idealised): a plane-parallel slab of
thickness ``d`` with absorption coefficient ``sigma_a`` and scattering coefficient
``sigma_s`` (both per unit length, the same length unit as ``d``), a
Henyey-Greenstein phase function of asymmetry ``g``, index-matched boundaries, a
collimated beam of irradiance ``E`` at normal incidence from above, and two
detectors that look along the normal: one above (reflectance) and one below
(transmittance).  The unscattered beam is not seen by the detectors.

Radiance scattered once and leaving the slab along the normal (depth z from the
lit face, extinction ``sigma_t = sigma_a + sigma_s``, normalised phase function
``p`` with integral 1 over the sphere, in 1/sr)::

    L_R = E sigma_s p(cos = -1) int_0^d exp(-2 sigma_t z) dz
        = E sigma_s p(-1) (1 - exp(-2 tau)) / (2 sigma_t)
    L_T = E sigma_s p(cos = +1) int_0^d exp(-sigma_t z) exp(-sigma_t (d - z)) dz
        = E sigma_s p(+1) d exp(-tau)

with optical thickness ``tau = sigma_t d``.  An ideal Lambertian reference under
the same beam has radiance ``E / pi``, so the reflectance and transmittance
factors are ``R = pi L_R / E`` and ``T = pi L_T / E``.  With the single-scattering
albedo ``omega = sigma_s / sigma_t`` and the Henyey-Greenstein values
``4 pi p(-1) = (1 - g) / (1 + g)**2`` and ``4 pi p(+1) = (1 + g) / (1 - g)**2``::

    R = omega (1 - g) / (1 + g)**2 * (1 - exp(-2 tau)) / 8
    T = omega (1 + g) / (1 - g)**2 * tau exp(-tau) / 4

These are radiance (bidirectional) factors, not hemispherical ones: for strongly
peaked phase functions they can exceed 1.

:func:`single_scattering_optics` gives the hemispherical fluxes of the first
order instead (normal and diffuse incidence), for the slab engines of
:mod:`harness.loop.effects`.

References
----------
S. Chandrasekhar (1960), Radiative Transfer, Dover (the formal solution of the
transfer equation in a plane-parallel slab; the exponential integrals E_n).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import expn

from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance, SlabOptics
from harness.physics.phase import azimuth_averaged_henyey_greenstein, henyey_greenstein

__all__ = ["single_scattering_optics", "slab_single_scattering"]


def slab_single_scattering(params: LeafParams) -> ReflectanceTransmittance:
    """Nadir reflectance and transmittance factors of single scattering.

    Exact for the geometry in the module docstring.

    Parameters
    ----------
    params : LeafParams
        N slabs (coefficients in 1/length, thickness in that length).

    Returns
    -------
    ReflectanceTransmittance
        ``R = pi L_R / E`` and ``T = pi L_T / E`` (unitless, shape (N,)), the
        unscattered beam excluded.
    """
    sigma_t = params.sigma_a + params.sigma_s
    tau = sigma_t * params.thickness
    backward = np.pi * henyey_greenstein(-1.0, params.g)
    forward = np.pi * henyey_greenstein(1.0, params.g)
    # sigma_s * (1 - exp(-2 tau)) / (2 sigma_t), written to stay finite as sigma_t -> 0
    reflect_path = params.sigma_s * params.thickness * _one_minus_exp_over_x(2.0 * tau)
    transmit_path = params.sigma_s * params.thickness * np.exp(-tau)
    return ReflectanceTransmittance(
        reflectance=backward * reflect_path, transmittance=forward * transmit_path
    )


@dataclass(frozen=True)
class _QuadratureWeights:
    mu: np.ndarray  # Gauss cosines on (0, 1)
    weight: np.ndarray  # their weights, summing to 1
    matrix: np.ndarray  # (n_mu, n_mu + 1): the factor of exp(-tau / mu_i) in the flux at column j
    total: np.ndarray  # (n_mu + 1,): the constant term of column j


@functools.lru_cache(maxsize=16)
def _first_order_weights(g: float, n_mu: int):
    """The tau-free factors of the first-order integrals of :func:`single_scattering_optics`.

    Columns j run over the Gauss cosines and then mu0 = 1.  R(mu0_j) = total_j -
    exp(-tau/mu0_j) (exp(-tau/mu) @ matrix)_j; T(mu0_j) = (exp(-tau/mu) @ matrix)_j -
    exp(-tau/mu0_j) total_j + tau exp(-tau/mu0_j) close_j, where close_j is the
    mu = mu0 term (the limit tau exp(-tau/mu0) / mu0**2 of the integrand).
    """
    mu, weight, same, opposite = azimuth_averaged_henyey_greenstein(g, n_mu)
    mu0 = np.append(mu, 1.0)
    m, m0 = mu[:, None], mu0[None, :]
    reflect = 2 * np.pi * weight[:, None] * opposite * m / (m + m0)
    diff = m - m0
    close = np.abs(diff) < 1e-9
    transmit = np.where(close, 0.0, 2 * np.pi * weight[:, None] * same * m / np.where(close, 1.0, diff))
    transmit_close = (2 * np.pi * weight[:, None] * same * m / m0**2 * close).sum(axis=0)
    return (_QuadratureWeights(mu, weight, reflect, reflect.sum(axis=0)),
            _QuadratureWeights(mu, weight, transmit, transmit.sum(axis=0)), transmit_close)


def _one_minus_exp_over_x(x):
    """(1 - exp(-x)) / x, equal to 1 at x = 0."""
    x = np.asarray(x, dtype=float)
    safe = np.where(x > 1e-12, x, 1.0)
    return np.where(x > 1e-12, -np.expm1(-safe) / safe, 1.0 - x / 2.0)


def single_scattering_optics(params: LeafParams, n_mu: int = 32) -> SlabOptics:
    """First-order hemispherical fluxes of index-matched slabs.

    For incidence cosine mu0 (irradiance E on a plane normal to the beam) the
    once-scattered fluxes over the incident flux E mu0 are::

        R(mu0) = 2 pi omega int_0^1 pbar(-mu, mu0) mu / (mu + mu0) (1 - exp(-tau (1/mu0 + 1/mu))) dmu
        T(mu0) = 2 pi omega int_0^1 pbar(mu, mu0) mu (exp(-tau/mu) - exp(-tau/mu0)) / (mu - mu0) dmu

    (the integrand of T is ``tau exp(-tau/mu0) / mu0**2`` times ``mu`` at
    mu = mu0), with the azimuth-averaged Henyey-Greenstein phase function pbar
    (1/sr, :func:`harness.physics.phase.azimuth_averaged_henyey_greenstein`).
    Diffuse (isotropic-radiance) incidence: ``2 int R(mu0) mu0 dmu0``, likewise T.
    The "multiple scattering off" slab engine of the closed loop.

    Parameters
    ----------
    params : LeafParams
        N slabs.
    n_mu : int
        Gauss-Legendre nodes on (0, 1) for the exit and entrance cosines.

    Returns
    -------
    SlabOptics
        Unitless, shape (N,).  ``transmittance`` includes the unscattered beam
        ``exp(-tau)``; ``diffuse_transmittance`` its diffuse-incidence
        counterpart ``2 E3(tau)``.
    """
    tau, omega = params.optical_thickness, params.albedo
    out = np.zeros((4, tau.size))
    for g in np.unique(params.g):
        sel = np.flatnonzero(params.g == g)
        reflect_weights, transmit_weights, transmit_close = _first_order_weights(round(float(g), 6), n_mu)
        mu = reflect_weights.mu
        t = tau[sel][:, None]
        e_mu, e_mu0 = np.exp(-t / mu), np.exp(-t / np.append(mu, 1.0))
        # exp(-tau (1/mu0 + 1/mu)) = exp(-tau/mu0) exp(-tau/mu): the mu-integrals become matrix
        # products, by einsum (BLAS threads on these small matrices only contend: a busy 2-core
        # machine made one product 30x slower)
        r_mu0 = reflect_weights.total - e_mu0 * np.einsum("ki,ij->kj", e_mu, reflect_weights.matrix)
        t_mu0 = np.einsum("ki,ij->kj", e_mu, transmit_weights.matrix) - e_mu0 * transmit_weights.total \
            + t * e_mu0 * transmit_close
        cosine_weights = reflect_weights.weight * mu
        om = omega[sel]
        out[0, sel] = om * r_mu0[:, -1]
        out[1, sel] = om * t_mu0[:, -1]
        out[2, sel] = om * 2.0 * np.einsum("kj,j->k", r_mu0[:, :-1], cosine_weights)
        out[3, sel] = om * 2.0 * np.einsum("kj,j->k", t_mu0[:, :-1], cosine_weights)
    direct = np.exp(-tau)
    diffuse_direct = 2.0 * expn(3, tau)  # unscattered part of diffuse incidence
    return SlabOptics(out[0], out[1] + direct, direct, out[2], out[3] + diffuse_direct)
