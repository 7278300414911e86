"""Spectral regions of a leaf spectrum: where the residual diagnosis and the reports split RMSE,
and the domain that water and dry matter are retrieved from (:data:`WATER_DRY_MATTER_DOMAIN_NM`).

The boundaries follow the leaf's absorbers: pigments below 700 nm, the red edge
of chlorophyll absorption 700-760 nm, the near-infrared plateau of weak
absorption to 1300 nm, and the water and dry-matter bands of the short-wave
infrared beyond.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_DOMAIN_WAVELENGTHS", "REGIONS", "WATER_DRY_MATTER_DOMAIN_NM", "domain_mask", "domain_points",
           "region_masks"]

#: Region name -> (lower, upper) wavelength, nm: [lower, upper) except the last, which includes upper.
REGIONS = {"VIS": (400.0, 700.0), "red_edge": (700.0, 760.0), "NIR": (760.0, 1300.0), "SWIR": (1300.0, 2500.0)}


def region_masks(wavelength_nm) -> dict[str, np.ndarray]:
    """Which wavelengths fall in each of :data:`REGIONS`.

    Parameters
    ----------
    wavelength_nm : array_like
        Wavelengths, nm.

    Returns
    -------
    dict of str to numpy.ndarray
        Region name -> boolean mask of ``wavelength_nm``; the regions do not overlap.
    """
    wl = np.asarray(wavelength_nm, dtype=float)
    last = list(REGIONS)[-1]
    return {name: (wl >= lo) & ((wl <= hi) if name == last else (wl < hi)) for name, (lo, hi) in REGIONS.items()}


#: Where water and dry matter are retrieved (nm, both ends included): the domain that Féret
#: et al. (2019) found best for EWT and LMA when PROSPECT is inverted on R and T, and that
#: the ``prospect`` R package's ``Invert_PROSPECT_OPT`` uses.  No pigment absorbs there, so
#: a visible-band error of the structure or of a K cannot trade against water or dry matter.
WATER_DRY_MATTER_DOMAIN_NM = (1700.0, 2400.0)
#: Fewer wavelengths than this in a domain and the domain is not used (the whole spectrum's
#: values stand): the subdomain fit frees up to 8 parameters from the R and T there.
MIN_DOMAIN_WAVELENGTHS = 10


def domain_mask(wavelength_nm, domain_nm=WATER_DRY_MATTER_DOMAIN_NM) -> np.ndarray:
    """Which wavelengths lie in ``domain_nm`` (lower, upper), both ends included.

    Parameters
    ----------
    wavelength_nm : array_like
        Wavelengths, nm.
    domain_nm : tuple of float
        (lower, upper), nm.

    Returns
    -------
    numpy.ndarray
        Boolean mask of ``wavelength_nm``.

    References
    ----------
    J.-B. Féret et al. (2019), Estimating leaf mass per area and equivalent water thickness
    based on leaf optical properties: Potential and limitations of physical modeling and
    machine learning, Remote Sens. Environ. 231, 110959.
    """
    lo, hi = (float(v) for v in domain_nm)
    if not lo < hi:
        raise ValueError(f"a spectral domain needs lower < upper, got {domain_nm}")
    wl = np.asarray(wavelength_nm, dtype=float)
    return (wl >= lo) & (wl <= hi)


def domain_points(wavelength_nm, reflectance, transmittance, domain_nm=WATER_DRY_MATTER_DOMAIN_NM):
    """The points of a leaf inside ``domain_nm`` where R and T are both finite, or None where
    they are fewer than :data:`MIN_DOMAIN_WAVELENGTHS` (the domain is then not used).

    Parameters
    ----------
    wavelength_nm, reflectance, transmittance : array_like
        The leaf (nm; unitless).
    domain_nm : tuple of float
        (lower, upper), nm (:func:`domain_mask`).

    Returns
    -------
    numpy.ndarray or None
        Boolean mask of ``wavelength_nm``.
    """
    inside = domain_mask(wavelength_nm, domain_nm) & np.isfinite(np.asarray(reflectance, dtype=float)) \
        & np.isfinite(np.asarray(transmittance, dtype=float))
    return inside if inside.sum() >= MIN_DOMAIN_WAVELENGTHS else None
