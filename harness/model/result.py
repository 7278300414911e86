"""Typed results shared by the renderers and the oracles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ReflectanceTransmittance:
    """Reflectance and transmittance factors (unitless), one entry per parameter set.

    Both are relative to an ideal Lambertian reference under the same illumination.
    """

    reflectance: np.ndarray
    transmittance: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "reflectance", np.asarray(self.reflectance, dtype=float))
        object.__setattr__(self, "transmittance", np.asarray(self.transmittance, dtype=float))
        if self.reflectance.shape != self.transmittance.shape:
            raise ValueError(
                f"reflectance shape {self.reflectance.shape} differs from "
                f"transmittance shape {self.transmittance.shape}"
            )
