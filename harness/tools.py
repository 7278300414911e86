"""Small helpers shared by every floor of the package (the lowest floor: imports numpy and the standard library only)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "rmse"]


def cache_dir() -> Path:
    """``$POVLEAF_CACHE``, else ``$XDG_CACHE_HOME/povleaf``, else ``~/.cache/povleaf``: renders and tables."""
    if "POVLEAF_CACHE" in os.environ:
        return Path(os.environ["POVLEAF_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "povleaf"


def rmse(x, axis: int | None = None):
    """Root mean square over the finite values of ``x``.

    Parameters
    ----------
    x : array_like
        Values, e.g. residuals (model - measured) in reflectance units.  NaN and
        infinities are left out (a residual is NaN where a point was not fitted).
    axis : int, optional
        Axis to reduce; default all values.

    Returns
    -------
    float or numpy.ndarray
        sqrt(mean(x**2)) over the finite values, in the unit of ``x``; NaN where
        there are none (a float when ``axis`` is None).
    """
    x = np.asarray(x, dtype=float)
    finite = np.isfinite(x)
    # the same sum and count as numpy.nanmean, so results match it bit for bit
    total = np.sum(np.where(finite, x, 0.0) ** 2, axis=axis)
    count = np.sum(finite, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)
    return float(out) if axis is None else out
