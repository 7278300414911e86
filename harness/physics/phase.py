"""The Henyey-Greenstein phase function, azimuth-averaged and delta-M truncated.

Angles are given by cosines: of the scattering angle (1 = forward) for the phase
function itself, of the directions (``mu`` > 0 up, < 0 down) for the
azimuth-averaged forms.  Two normalisations appear and are kept apart by name:

* :func:`henyey_greenstein` and :func:`azimuth_averaged_henyey_greenstein`: the
  phase function per steradian, ``int p dOmega = 1`` over the sphere (1/sr).
* :func:`phase_matrix`: ``4 pi`` times that, ``(1/2) int_{-1}^{1} p(mu, mu') dmu' = 1``
  (unitless; 1 for isotropic scattering), the form the successive orders and
  iadpython's redistribution matrices use.

Delta-M (Wiscombe 1977): the Henyey-Greenstein Legendre moments are ``g**l``.
Truncated at ``n_terms`` terms, the part ``f = g**n_terms`` that the truncation
cannot hold goes into a forward delta, which is unscattered light to the
transport; the rest has moments ``(g**l - f) / (1 - f)``, ``l < n_terms``, and
albedo and optical thickness are rescaled (:func:`delta_m_scaling`).  For
``g <= 0`` the remainder is a backward peak, not a forward one: there ``f = 0``
and the series is truncated plainly (a forward delta of weight ``0.9**32`` at
``g = -0.9`` made adding-doubling's thin-slab transmittance 21% high).

References
----------
L. G. Henyey and J. L. Greenstein (1941), "Diffuse radiation in the Galaxy",
Astrophys. J. 93, 70-83.
W. J. Wiscombe (1977), "The delta-M method: rapid yet accurate radiative flux
calculations for strongly asymmetric phase functions", J. Atmos. Sci. 34,
1408-1422.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.polynomial import legendre

from harness.physics.quadrature import hemisphere_quadrature

__all__ = [
    "azimuth_averaged_henyey_greenstein",
    "delta_m_fraction",
    "delta_m_moments",
    "delta_m_scaling",
    "henyey_greenstein",
    "phase_matrix",
]


def henyey_greenstein(cos_theta, g):
    """Henyey-Greenstein phase function, normalised to 1 over the sphere.

    Parameters
    ----------
    cos_theta : array_like
        Cosine of the scattering angle (1 = forward), unitless.
    g : array_like
        Asymmetry parameter (mean cosine), -1 < g < 1, unitless.

    Returns
    -------
    ndarray
        ``(1 - g**2) / (4 pi (1 + g**2 - 2 g cos_theta)**1.5)``, in 1/sr.

    References
    ----------
    Henyey and Greenstein (1941).
    """
    cos_theta = np.asarray(cos_theta, dtype=float)
    g = np.asarray(g, dtype=float)
    return (1.0 - g**2) / (4.0 * np.pi * (1.0 + g**2 - 2.0 * g * cos_theta) ** 1.5)


@functools.lru_cache(maxsize=16)
def azimuth_averaged_henyey_greenstein(g: float, n_mu: int, n_phi: int = 256):
    """Henyey-Greenstein averaged over azimuth, on a Gauss hemisphere quadrature.

    Parameters
    ----------
    g : float
        Asymmetry parameter, unitless.
    n_mu : int
        Gauss-Legendre nodes on (0, 1) (:func:`harness.physics.quadrature.hemisphere_quadrature`).
    n_phi : int
        Midpoint nodes of the azimuth average over (0, pi) (the phase function is
        even in the azimuth difference).

    Returns
    -------
    mu : ndarray, shape (n_mu,)
        The Gauss cosines (unitless).
    weight : ndarray, shape (n_mu,)
        Their weights, summing to 1.
    same : ndarray, shape (n_mu, n_mu + 1)
        ``pbar(mu_i, mu_j)``, both directions in the same hemisphere, 1/sr.
        Columns run over the nodes and then mu = 1 (the normal beam).
    opposite : ndarray, shape (n_mu, n_mu + 1)
        ``pbar(-mu_i, mu_j)``, directions in opposite hemispheres, 1/sr.

    Notes
    -----
    Cached (the arrays are shared between callers: do not modify them).
    """
    mu, weight = hemisphere_quadrature(n_mu)
    mu0 = np.append(mu, 1.0)
    phi = (np.arange(n_phi) + 0.5) * np.pi / n_phi
    sin_i = np.sqrt(1.0 - mu**2)[:, None, None]
    sin_j = np.sqrt(1.0 - mu0**2)[None, :, None]
    cross = sin_i * sin_j * np.cos(phi)[None, None, :]
    prod = mu[:, None, None] * mu0[None, :, None]
    same = henyey_greenstein(prod + cross, g).mean(axis=2)
    opposite = henyey_greenstein(-prod + cross, g).mean(axis=2)
    return mu, weight, same, opposite


def delta_m_fraction(g: float, n_terms: int) -> float:
    """Delta-M forward-peak fraction of a Henyey-Greenstein phase function.

    Parameters
    ----------
    g : float
        Asymmetry parameter, unitless.
    n_terms : int
        Legendre terms kept (moments ``0 .. n_terms - 1``).

    Returns
    -------
    float
        ``f = g**n_terms`` for ``g > 0``, else 0 (module docstring), unitless.

    References
    ----------
    Wiscombe (1977).
    """
    return float(g) ** n_terms if g > 0.0 else 0.0


def delta_m_moments(g: float, n_terms: int) -> tuple[float, np.ndarray]:
    """Delta-M truncation of Henyey-Greenstein: forward fraction and Legendre moments.

    Parameters
    ----------
    g : float
        Asymmetry parameter, unitless.
    n_terms : int
        Legendre terms kept.

    Returns
    -------
    f : float
        :func:`delta_m_fraction`, unitless.
    moments : ndarray, shape (n_terms,)
        ``(g**l - f) / (1 - f)``, l = 0 .. n_terms - 1 (``moments[0] == 1``);
        the phase function is ``f`` times a forward delta plus ``1 - f`` times
        ``sum_l (2l + 1) moments_l P_l(cos) / (4 pi)``.

    References
    ----------
    Wiscombe (1977).
    """
    f = delta_m_fraction(g, n_terms)
    return f, (float(g) ** np.arange(n_terms) - f) / (1.0 - f)


def delta_m_scaling(albedo, optical_thickness, f):
    """Albedo and optical thickness of the delta-M problem.

    Parameters
    ----------
    albedo : array_like
        Single-scattering albedo omega, unitless.
    optical_thickness : array_like
        tau, unitless.
    f : array_like
        Forward-peak fraction (:func:`delta_m_fraction`), unitless.

    Returns
    -------
    albedo : ndarray or float
        ``omega (1 - f) / (1 - omega f)``, unitless.
    optical_thickness : ndarray or float
        ``(1 - omega f) tau``, unitless: the peak's share of scattering travels
        with the unscattered beam.

    References
    ----------
    Wiscombe (1977).
    """
    peak = albedo * f
    return (albedo - peak) / (1.0 - peak), (1.0 - peak) * optical_thickness


def phase_matrix(moments: np.ndarray, mu_out, mu_in) -> np.ndarray:
    """Azimuth-averaged phase function ``p(mu_out, mu_in)`` from its Legendre moments.

    Parameters
    ----------
    moments : ndarray, shape (L,)
        Legendre moments (``moments[0] == 1`` for a normalised phase function),
        e.g. the second return of :func:`delta_m_moments`.
    mu_out, mu_in : array_like
        Direction cosines in [-1, 1] (> 0 up), unitless.

    Returns
    -------
    ndarray, shape (len(mu_out), len(mu_in))
        ``sum_l (2l + 1) moments_l P_l(mu_out) P_l(mu_in)``, normalised so that
        ``(1/2) int_{-1}^{1} p(mu, mu') dmu' = moments[0]`` (unitless; divide by
        4 pi for 1/sr).  Reciprocal, and ``p(-mu, -mu') = p(mu, mu')``.

    References
    ----------
    S. Chandrasekhar (1960), Radiative Transfer, Dover (the azimuth-independent
    term of the addition theorem of Legendre polynomials).
    """
    degree = np.arange(moments.size)
    p_out = legendre.legvander(np.asarray(mu_out, float), moments.size - 1)
    p_in = legendre.legvander(np.asarray(mu_in, float), moments.size - 1)
    return (p_out * ((2 * degree + 1) * moments)) @ p_in.T
