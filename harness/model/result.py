"""Typed results shared by the renderers, the oracles and the slab engines."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ReflectanceTransmittance", "SlabOptics"]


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


@dataclass(frozen=True)
class SlabOptics(ReflectanceTransmittance):
    """Hemispherical fluxes of N index-matched slabs: what a slab engine returns.

    The slabs are symmetric, so every value holds for light from either side.
    All attributes are unitless fractions of the incident flux, shape (N,).

    Attributes
    ----------
    reflectance, transmittance : ndarray
        Normal collimated incidence; ``transmittance`` includes the unscattered
        beam (what an integrating sphere sees).
    unscattered_transmittance : ndarray
        The unscattered part of ``transmittance``, ``exp(-tau)``.
    diffuse_reflectance, diffuse_transmittance : ndarray
        Diffuse (isotropic-radiance) incidence, T total; the adding formulas of
        interfaces and layers (:mod:`harness.physics.plate`) need them.
    """

    unscattered_transmittance: np.ndarray = None
    diffuse_reflectance: np.ndarray = None
    diffuse_transmittance: np.ndarray = None

    def __post_init__(self):
        super().__post_init__()
        for name in ("unscattered_transmittance", "diffuse_reflectance", "diffuse_transmittance"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != self.reflectance.shape:
                raise ValueError(f"{name} shape {value.shape} differs from {self.reflectance.shape}")
            object.__setattr__(self, name, value)

    @property
    def diffuse_part_of_transmittance(self) -> np.ndarray:
        """``transmittance - unscattered_transmittance`` (unitless)."""
        return self.transmittance - self.unscattered_transmittance
