"""The measurement noise of a leaf spectrum: from its replicates, or estimated.

The closed loop's verdict ("explained within noise" or "unexplained residual")
compares the final residual with the noise, so the noise has to be known.

* **Replicates.** Where a file holds several R and T spectra of one leaf (the
  EcoSIS ``spectra_db`` form, :func:`harness.io.spectra.read_spectra`), the noise
  of their mean is the per-wavelength standard error ``s / sqrt(n)``.
* **One spectrum.** White noise shows in the second differences of a finely
  sampled spectrum: for independent noise of standard deviation sigma,
  ``y[i-1] - 2 y[i] + y[i+1]`` has variance ``6 sigma^2`` while the signal's
  curvature adds little where the step is short.  The median absolute second
  difference (robust to absorption features) gives sigma per region of
  :data:`harness.model.regions.REGIONS`.  Coarse sampling turns curvature into
  apparent noise, so the difference estimate is used only for steps of at most
  :data:`MAX_DIFFERENCE_STEP_NM`; and an instrument's smoothing (its bandpass)
  hides noise from differences altogether, so the estimate never falls below
  :data:`NOISE_FLOOR`: the calibration and repeatability error of an
  integrating-sphere measurement, which no difference can see.

Returns per-wavelength sigma arrays; nothing here reads files.

References
----------
.. [1] T. Gasser, L. Sroka, C. Jennen-Steinmetz (1986). Residual variance and
   residual pattern in nonlinear regression. Biometrika 73, 625-633 (difference
   estimators of the noise variance).
.. [2] P. Hall, J. W. Kay, D. M. Titterington (1990). Asymptotically optimal
   difference-based estimation of variance in nonparametric regression.
   Biometrika 77, 521-528.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.model.regions import region_masks
from harness.tools import rmse

__all__ = ["NOISE_FLOOR", "MAX_DIFFERENCE_STEP_NM", "NoiseEstimate", "difference_sigma", "estimate_noise",
           "noise_from_replicates"]

#: Smallest noise (1 sigma, reflectance or transmittance units) the verdict assumes: the
#: repeatability of an integrating-sphere leaf measurement, below which second
#: differences of a smoothed spectrum cannot see.
NOISE_FLOOR = 1e-3
#: Longest wavelength step (nm) at which second differences measure noise rather than curvature.
MAX_DIFFERENCE_STEP_NM = 2.0
#: Consistency factor of the median absolute deviation for a normal distribution.
_MAD_TO_SIGMA = 1.482602218505602


@dataclass(frozen=True)
class NoiseEstimate:
    """Per-wavelength 1-sigma noise of a leaf's R and T (unitless), and where it came from.

    ``source``: ``"replicates"`` (standard error of the replicate mean),
    ``"differences"`` (second differences, floored) or ``"floor"``.
    """

    sigma_r: np.ndarray
    sigma_t: np.ndarray
    source: str

    def rms(self, use=None) -> float:
        """RMS of the noise over R and T (at the points ``use``, default all)."""
        r, t = self.sigma_r, self.sigma_t
        if use is not None:
            r, t = r[use], t[use]
        return rmse(np.concatenate([r, t]))


def difference_sigma(values) -> float:
    """Noise sigma of a uniformly sampled series from its median absolute second difference.

    Parameters
    ----------
    values : array_like
        The series (NaNs are dropped from the differences).

    Returns
    -------
    float
        ``1.4826 median |d2| / sqrt(6)``; NaN for fewer than 3 finite points.
    """
    y = np.asarray(values, dtype=float)
    d2 = y[:-2] - 2.0 * y[1:-1] + y[2:]
    d2 = d2[np.isfinite(d2)]
    if d2.size == 0:
        return float("nan")
    return float(_MAD_TO_SIGMA * np.median(np.abs(d2)) / np.sqrt(6.0))


def estimate_noise(wavelength_nm, reflectance, transmittance, *, floor: float = NOISE_FLOOR) -> NoiseEstimate:
    """Noise of one R, T spectrum without replicates (module docstring).

    Parameters
    ----------
    wavelength_nm : array_like
        Ascending wavelengths, nm.
    reflectance, transmittance : array_like
        The spectra (unitless; NaN where missing).
    floor : float
        Smallest sigma returned (unitless).

    Returns
    -------
    NoiseEstimate
        Per-region sigma of R and T from second differences where the median step
        is at most :data:`MAX_DIFFERENCE_STEP_NM`, never below ``floor``; else ``floor``.
    """
    wl = np.asarray(wavelength_nm, dtype=float)
    r = np.asarray(reflectance, dtype=float)
    t = np.asarray(transmittance, dtype=float)
    sigma_r = np.full(wl.shape, float(floor))
    sigma_t = np.full(wl.shape, float(floor))
    if wl.size < 3 or not np.median(np.diff(wl)) <= MAX_DIFFERENCE_STEP_NM:
        return NoiseEstimate(sigma_r, sigma_t, "floor")
    for sel in region_masks(wl).values():
        if sel.sum() < 3:
            continue
        for sigma, y in ((sigma_r, r), (sigma_t, t)):
            s = difference_sigma(y[sel])
            if np.isfinite(s):
                sigma[sel] = max(float(floor), s)
    return NoiseEstimate(sigma_r, sigma_t, "differences")


def noise_from_replicates(std_r, std_t, count_r, count_t) -> NoiseEstimate:
    """Standard error of the mean of replicate spectra.

    Parameters
    ----------
    std_r, std_t : array_like
        Per-wavelength sample standard deviations of the R and T replicates (unitless).
    count_r, count_t : int or array_like
        Number of replicates (per wavelength, or one number), each >= 2.

    Returns
    -------
    NoiseEstimate
        ``std / sqrt(count)`` for R and T, ``source="replicates"``.
    """
    out = []
    for std, count in ((std_r, count_r), (std_t, count_t)):
        s = np.asarray(std, dtype=float)
        n = np.broadcast_to(np.asarray(count, dtype=float), s.shape)
        if np.any(n[np.isfinite(s)] < 2):
            raise ValueError("a replicate standard error needs at least 2 replicates")
        out.append(s / np.sqrt(n))
    return NoiseEstimate(out[0], out[1], "replicates")
