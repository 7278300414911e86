"""Spectral regions of a leaf spectrum: where the residual diagnosis and the reports split RMSE.

The boundaries follow the leaf's absorbers: pigments below 700 nm, the red edge
of chlorophyll absorption 700-760 nm, the near-infrared plateau of weak
absorption to 1300 nm, and the water and dry-matter bands of the short-wave
infrared beyond.
"""

from __future__ import annotations

import numpy as np

__all__ = ["REGIONS", "region_masks"]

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
