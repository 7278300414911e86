"""Read the OpenEXR images POV-Ray writes (RGB half floats, linear)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR


def read_exr_rgb(path: Path) -> np.ndarray:
    """Pixels of an RGB OpenEXR file as float64, shape (height, width, 3).

    POV-Ray 3.7 stores half floats: 11 significant bits, a relative rounding
    error of at most 2**-11 (4.9e-4) and typically half that.
    """
    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        if "RGB" in channels:
            pixels = channels["RGB"].pixels
        elif all(c in channels for c in "RGB"):
            pixels = np.stack([channels[c].pixels for c in "RGB"], axis=-1)
        else:
            raise ValueError(f"{path} has channels {sorted(channels)}, expected R, G, B")
    pixels = np.asarray(pixels, dtype=np.float64)
    if pixels.ndim != 3 or pixels.shape[-1] != 3:
        raise ValueError(f"{path} pixels have shape {pixels.shape}, expected (h, w, 3)")
    return pixels
