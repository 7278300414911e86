"""Rendered single scattering against the closed form: the grid and the comparison."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance

__all__ = ["ABS_TOL", "Comparison", "OPTICAL_THICKNESS", "REL_TOL", "validation_grid"]

#: Acceptance: |rendered - exact| <= max(ABS_TOL, REL_TOL * exact), for R and T apart.
ABS_TOL = 5e-4
REL_TOL = 5e-3


#: tau 0.05-10, evenly spaced in log, rounded to 12 digits: numpy's SIMD log and exp differ in the
#: last bit between CPUs, and the grid's numbers name its renders (cache key, manifest hash).
OPTICAL_THICKNESS = tuple(float(f"{t:.12g}") for t in np.geomspace(0.05, 10.0, 8))


def validation_grid(
    optical_thickness=OPTICAL_THICKNESS,
    albedo=(0.01, 0.25, 0.5, 0.75, 0.99),
    asymmetry=(-0.9, -0.5, 0.0, 0.5, 0.9),
    thickness: float = 1.0,
) -> LeafParams:
    """Every combination of optical thickness, single-scattering albedo and g.

    The default is 8 x 5 x 5 = 200 slabs spanning tau 0.05-10 and g -0.9 to 0.9.
    """
    tau, omega, g = (a.ravel() for a in np.meshgrid(np.asarray(optical_thickness, dtype=float), albedo, asymmetry,
                                                    indexing="ij"))
    sigma_t = tau / thickness
    return LeafParams(sigma_t * (1.0 - omega), sigma_t * omega, g, thickness)


@dataclass(frozen=True)
class Comparison:
    """Rendered against exact values, with each point's error over its tolerance."""

    params: LeafParams
    rendered: ReflectanceTransmittance
    exact: ReflectanceTransmittance

    def _ratio(self, rendered, exact):
        return np.abs(rendered - exact) / np.maximum(ABS_TOL, REL_TOL * np.abs(exact))

    @property
    def reflectance_ratio(self) -> np.ndarray:
        """|error| / tolerance of R; <= 1 passes."""
        return self._ratio(self.rendered.reflectance, self.exact.reflectance)

    @property
    def transmittance_ratio(self) -> np.ndarray:
        """|error| / tolerance of T; <= 1 passes."""
        return self._ratio(self.rendered.transmittance, self.exact.transmittance)

    @property
    def passed(self) -> bool:
        return bool(max(self.reflectance_ratio.max(), self.transmittance_ratio.max()) <= 1.0)

    def worst(self) -> dict:
        """The worst point over R and T, as plain numbers."""
        which = "reflectance" if self.reflectance_ratio.max() >= self.transmittance_ratio.max() else "transmittance"
        ratio = getattr(self, f"{which}_ratio")
        i = int(np.argmax(ratio))
        return {
            "quantity": which,
            "index": i,
            "sigma_a": float(self.params.sigma_a[i]),
            "sigma_s": float(self.params.sigma_s[i]),
            "g": float(self.params.g[i]),
            "thickness": float(self.params.thickness[i]),
            "rendered": float(getattr(self.rendered, which)[i]),
            "exact": float(getattr(self.exact, which)[i]),
            "error_over_tolerance": float(ratio[i]),
        }
