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
"""

from __future__ import annotations

import numpy as np

from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance


def henyey_greenstein(cos_theta, g):
    """Henyey-Greenstein phase function normalised to 1 over the sphere, in 1/sr.

    ``cos_theta`` is the cosine of the scattering angle (1 = forward), ``g`` the
    asymmetry parameter (mean cosine), -1 < g < 1.
    """
    cos_theta = np.asarray(cos_theta, dtype=float)
    g = np.asarray(g, dtype=float)
    return (1.0 - g**2) / (4.0 * np.pi * (1.0 + g**2 - 2.0 * g * cos_theta) ** 1.5)


def slab_single_scattering(params: LeafParams) -> ReflectanceTransmittance:
    """Nadir reflectance and transmittance factors of single scattering (unitless).

    Exact for the geometry in the module docstring; ``params`` holds N slabs.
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


def _one_minus_exp_over_x(x):
    """(1 - exp(-x)) / x, equal to 1 at x = 0."""
    x = np.asarray(x, dtype=float)
    safe = np.where(x > 1e-12, x, 1.0)
    return np.where(x > 1e-12, -np.expm1(-safe) / safe, 1.0 - x / 2.0)
