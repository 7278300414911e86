"""The closed loop's verdict on a fitted leaf: explained within noise, or not, and where.

The final residual of a fit is compared with the measurement noise
(:mod:`harness.loop.noise`) through the noise-normalised RMS::

    ratio = sqrt(mean((residual / sigma)^2))     over R and T at the fitted points

which is about 1 when the model explains the spectrum down to white noise.  A
ratio up to :data:`VERDICT_RATIO` reads "explained within noise"; above it,
"unexplained residual": something the model (or its effect library) lacks.
The verdict says where that residual lies: the spectral region with the largest
ratio, whether R or T carries more of it, and whether it is mainly in R + T
(an absorption error: light missing or extra) or in R - T (a scattering or
surface error: light moved between the two sides).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from harness.loop.noise import NoiseEstimate
from harness.model.regions import region_masks
from harness.tools import rmse

__all__ = ["EXPLAINED", "UNEXPLAINED", "VERDICT_RATIO", "Verdict", "judge"]

EXPLAINED = "explained within noise"
UNEXPLAINED = "unexplained residual"
#: Largest noise-normalised residual RMS still read as noise (unitless).
VERDICT_RATIO = 1.5


@dataclass(frozen=True)
class Verdict:
    """The verdict on one fit.

    ``ratio``: noise-normalised residual RMS (unitless); ``residual_rms``,
    ``noise_rms``: plain RMS of the residual and of sigma over R and T;
    ``region_ratio``: {region: ratio there}; ``r_ratio``, ``t_ratio``: over R and T
    alone; ``sum_rms``, ``difference_rms``: RMS of the R + T and R - T residuals.
    """

    label: str
    ratio: float
    residual_rms: float
    noise_rms: float
    noise_source: str
    region_ratio: Mapping[str, float]
    r_ratio: float
    t_ratio: float
    sum_rms: float
    difference_rms: float

    @property
    def explained(self) -> bool:
        return self.label == EXPLAINED

    @property
    def where(self) -> str:
        """Where the residual lies, in words ('' when explained)."""
        if self.explained:
            return ""
        region = max(self.region_ratio, key=self.region_ratio.get) if self.region_ratio else "all"
        side = "R" if self.r_ratio >= self.t_ratio else "T"
        kind = "R+T (absorption)" if self.sum_rms >= self.difference_rms else "R-T (scattering/surface)"
        return f"{region}, mostly {side}, mostly {kind}"


def _ratio(res: np.ndarray, sigma: np.ndarray) -> float:
    ok = np.isfinite(res)
    return rmse(res[ok] / sigma[ok])


def judge(wavelength_nm, residual_r, residual_t, noise: NoiseEstimate, *,
          threshold: float = VERDICT_RATIO) -> Verdict:
    """The verdict on residuals (model minus measurement; NaN where not fitted).

    Parameters
    ----------
    wavelength_nm : array_like
        Wavelengths, nm.
    residual_r, residual_t : array_like
        Residuals of R and T (unitless), NaN at points left out.
    noise : NoiseEstimate
        Per-wavelength sigma at the same wavelengths.
    threshold : float
        Largest ratio read as noise.

    Returns
    -------
    Verdict
    """
    wl = np.asarray(wavelength_nm, dtype=float)
    rr = np.asarray(residual_r, dtype=float)
    rt = np.asarray(residual_t, dtype=float)
    use = np.isfinite(rr) & np.isfinite(rt)
    if not use.any():
        raise ValueError("no fitted points to judge")
    both_res = np.concatenate([rr[use], rt[use]])
    both_sigma = np.concatenate([noise.sigma_r[use], noise.sigma_t[use]])
    ratio = _ratio(both_res, both_sigma)
    regions = {}
    for name, mask in region_masks(wl).items():
        sel = use & mask
        if sel.any():
            regions[name] = _ratio(np.concatenate([rr[sel], rt[sel]]),
                                   np.concatenate([noise.sigma_r[sel], noise.sigma_t[sel]]))
    return Verdict(
        label=EXPLAINED if ratio <= threshold else UNEXPLAINED, ratio=ratio,
        residual_rms=rmse(both_res), noise_rms=rmse(both_sigma),
        noise_source=noise.source, region_ratio=regions,
        r_ratio=_ratio(rr[use], noise.sigma_r[use]), t_ratio=_ratio(rt[use], noise.sigma_t[use]),
        sum_rms=rmse(rr[use] + rt[use]), difference_rms=rmse(rr[use] - rt[use]),
    )
