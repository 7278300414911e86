"""Small helpers shared by every floor of the package (the lowest floor: imports numpy and the standard library only)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["cache_dir", "rmse", "stored_array"]


def cache_dir() -> Path:
    """``$POVLEAF_CACHE``, else ``$XDG_CACHE_HOME/povleaf``, else ``~/.cache/povleaf``: renders and tables."""
    if "POVLEAF_CACHE" in os.environ:
        return Path(os.environ["POVLEAF_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "povleaf"


def stored_array(folder: str, name: str, shape: tuple[int, ...], compute: Callable[[], np.ndarray]) -> np.ndarray:
    """An array kept in ``<cache_dir()>/<folder>/<name>``: read if an earlier process stored it, else computed.

    Parameters
    ----------
    folder, name : str
        Where in the cache folder; the name must hold everything the values depend on.
    shape : tuple of int
        The array's shape; a stored file of another shape or with non-finite values
        is computed again (and replaced).
    compute : callable
        ``compute()`` returns the array (float).

    Returns
    -------
    numpy.ndarray
        The values.  A new file is written to a temporary name and renamed, so that
        concurrent workers see a whole file or none; an unwritable cache is skipped.
    """
    path = cache_dir() / folder / name
    try:
        values = np.load(path, allow_pickle=False)
        if values.shape == tuple(shape) and np.isfinite(values).all():
            return values
    except (OSError, ValueError):
        pass
    values = np.asarray(compute(), dtype=float)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{name}.", suffix=".tmp", delete=False) as f:
            np.save(f, values, allow_pickle=False)
        os.replace(f.name, path)
    except OSError:
        pass
    return values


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
