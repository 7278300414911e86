"""Read the RGB OpenEXR images the renderers write (linear radiance).

POV-Ray 3.7 writes half floats; Blender Cycles is told to write 32-bit floats
(:mod:`harness.render.cycles`).  One reader serves both.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR

__all__ = ["read_exr_rgb"]


def read_exr_rgb(path: Path, pixel_type: type | None = None) -> np.ndarray:
    """Pixels of an RGB OpenEXR file.

    Half floats (POV-Ray 3.7's) carry 11 significant bits: a relative rounding
    error of at most 2**-11 (4.9e-4), typically half that.

    Parameters
    ----------
    path : Path
        The image, with channels R, G, B (separate or as one "RGB" layer).
    pixel_type : numpy dtype, optional
        The type the file must store (``np.float16``, ``np.float32``); any if None.

    Returns
    -------
    ndarray, shape (height, width, 3)
        Linear RGB values as float64 (exact for both half and 32-bit floats).

    Raises
    ------
    ValueError
        If R, G, B are missing, the pixels are not (height, width, 3), or their
        stored type is not ``pixel_type``.
    """
    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        if "RGB" in channels:
            pixels = np.asarray(channels["RGB"].pixels)
        elif all(c in channels for c in "RGB"):
            pixels = np.stack([np.asarray(channels[c].pixels) for c in "RGB"], axis=-1)
        else:
            raise ValueError(f"{path} has channels {sorted(channels)}, expected R, G, B")
    if pixel_type is not None and pixels.dtype != pixel_type:
        raise ValueError(f"{path} holds {pixels.dtype} pixels, expected {np.dtype(pixel_type)}")
    if pixels.ndim != 3 or pixels.shape[-1] != 3:
        raise ValueError(f"{path} pixels have shape {pixels.shape}, expected (h, w, 3)")
    return pixels.astype(np.float64)
