"""A pile of absorbing plates: the generalised plate model of a leaf's interior.

A slab scatters in its volume.  A leaf can also be modelled with no volume
scattering at all: a pile of ``N`` compact absorbing plates separated by air,
where all scattering is reflection and refraction at the plates' faces (Allen et
al. 1970, the structure of PROSPECT, Jacquemoud and Baret 1990).  ``N`` need not
be an integer: Stokes' (1862) closed form for a pile of plates is continuous in
``N``.  The whole leaf holds the absorption optical depth ``tau_a``; each plate
holds ``tau_a / N``.

Light inside a plate is taken as isotropic, so a plate of normal absorption depth
``k`` transmits the diffuse fraction

    tau(k) = (1 - k) exp(-k) + k^2 E1(k)

(the mean of ``exp(-k / mu)`` over an isotropic flux, E1 the exponential
integral).  The top plate's outer face takes the incident beam with the
transmissivity averaged over a cone of half-width ``alpha``
(:func:`harness.physics.plate.average_transmissivity`); every other face sees
diffuse light.  All fluxes are unitless fractions of the incident flux.

References
----------
G. G. Stokes (1862), "On the intensity of the light reflected from or
transmitted through a pile of plates", Proc. R. Soc. Lond. 11, 545-556.
W. A. Allen, H. W. Gausman and A. J. Richardson (1970), "Mean effective optical
constants of cotton leaves", J. Opt. Soc. Am. 60, 542-547.
S. Jacquemoud and F. Baret (1990), "PROSPECT: a model of leaf optical properties
spectra", Remote Sens. Environ. 34, 75-91.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import exp1

from harness.physics.plate import average_transmissivity, diffuse_face_transmissivities

__all__ = ["PlateStack", "diffuse_plate_transmissivity", "plate_stack"]


@dataclass(frozen=True)
class PlateStack:
    """R and T of a pile of plates for the incident beam (unitless arrays).

    ``unscattered_transmittance`` is zero: the model takes the light inside every plate as
    isotropic, so no part of T is the unscattered beam (an integrating sphere's total is ``transmittance``).
    """

    reflectance: np.ndarray
    transmittance: np.ndarray
    unscattered_transmittance: np.ndarray


def diffuse_plate_transmissivity(k) -> np.ndarray:
    """Fraction of isotropic light a plate of normal absorption depth ``k`` (>= 0) transmits.

    Parameters
    ----------
    k : array_like
        Absorption optical depth of the plate at normal incidence, unitless, >= 0.

    Returns
    -------
    ndarray
        ``(1 - k) exp(-k) + k**2 E1(k)``, 1 at ``k = 0`` (unitless).

    References
    ----------
    Allen et al. (1970); Jacquemoud and Baret (1990), eq. 2.
    """
    k = np.asarray(k, dtype=float)
    if np.any(k < 0) or not np.all(np.isfinite(k)):
        raise ValueError("plate absorption depths must be finite and >= 0")
    positive = np.where(k > 0, k, 1.0)  # E1(0) is infinite, k**2 E1(k) -> 0
    return np.where(k > 0, (1.0 - k) * np.exp(-k) + k**2 * exp1(positive), 1.0)


def plate_stack(tau_a, n, plates: float, alpha_deg: float = 40.0) -> PlateStack:
    """A pile of ``plates`` plates of index ``n`` sharing the absorption depth ``tau_a``.

    Parameters
    ----------
    tau_a : array_like
        Absorption optical depth of the whole leaf per wavelength, unitless, >= 0.
    n : array_like
        Refractive index of the plates per wavelength (> 1), unitless.
    plates : float
        Number of plates ``N`` >= 1 (real: Stokes' pile formula is continuous in N).
    alpha_deg : float
        Half-width of the cone of incidence on the top face, degrees (PROSPECT: 40).

    Returns
    -------
    PlateStack
        Unitless R and T for the beam from above.

    References
    ----------
    Stokes (1862); Jacquemoud and Baret (1990).
    """
    plates = float(plates)
    if not plates >= 1.0:
        raise ValueError(f"plates must be >= 1, got {plates!r}")
    n = np.asarray(n, dtype=float)
    trans = diffuse_plate_transmissivity(np.asarray(tau_a, dtype=float) / plates)
    t_alpha = average_transmissivity(alpha_deg, n)
    t12, t21 = diffuse_face_transmissivities(n)  # isotropic light into and out of a plate
    r12, r21 = 1.0 - t12, 1.0 - t21
    interreflection = 1.0 / (1.0 - r21**2 * trans**2)
    # the top plate for the beam, and one plate for isotropic light from either side
    t_top = t_alpha * trans * t21 * interreflection
    r_top = (1.0 - t_alpha) + r21 * trans * t_top
    t_one = t12 * trans * t21 * interreflection
    r_one = r12 + r21 * trans * t_one
    r_sub, t_sub = _pile(r_one, t_one, plates - 1.0)
    below = 1.0 / (1.0 - r_sub * r_one)
    reflectance = r_top + t_top * r_sub * t_one * below
    transmittance = t_top * t_sub * below
    return PlateStack(reflectance, transmittance, np.zeros_like(transmittance))


def _pile(r, t, count: float) -> tuple[np.ndarray, np.ndarray]:
    """Stokes' R and T of ``count`` identical plates, each of diffuse ``r`` and ``t``."""
    lossless = r + t >= 1.0
    r_safe = np.where(lossless, 0.5, r)
    t_safe = np.where(lossless, 0.5 - 1e-9, t)
    d = np.sqrt((1 + r_safe + t_safe) * (1 + r_safe - t_safe) * (1 - r_safe + t_safe) * (1 - r_safe - t_safe))
    a = (1 + r_safe**2 - t_safe**2 + d) / (2 * r_safe)
    b = (1 - r_safe**2 + t_safe**2 + d) / (2 * t_safe)
    b_power = b**count
    denom = a**2 * b_power**2 - 1
    r_pile = a * (b_power**2 - 1) / denom
    t_pile = b_power * (a**2 - 1) / denom
    # no absorption: T = t / (t + (1 - t) count)
    t_lossless = t / (t + (1 - t) * count)
    return np.where(lossless, 1 - t_lossless, r_pile), np.where(lossless, t_lossless, t_pile)
