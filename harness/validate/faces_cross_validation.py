"""Cross-renderer validation of slabs with dielectric faces.

Three answers for the same slab (sigma_a, sigma_s, g, d) whose two faces are an index
step n against air, all for a beam along the normal and a hemispherical detector
(an integrating sphere):

* POV-Ray with the faces as geometry inside its transport
  (:func:`harness.render.dielectric_orders.dielectric_successive_orders`: refraction,
  Fresnel reflection and total internal reflection at every face, successive orders);
* Blender Cycles with a smooth Glass BSDF on the slab's surface, by reciprocity under a
  uniform sky (:func:`harness.render.cycles.render_cycles_faces`), with its Monte Carlo
  standard error;
* adding-doubling with Fresnel boundaries (iadpython's ``Sample(n=...)``,
  :func:`harness.physics.dielectric_slab.dielectric_slab`), the exact reference.

Agreement criteria: POV-Ray within :data:`POV_TOLERANCE` of adding-doubling; Cycles within
``CYCLES_SIGMAS`` standard errors plus ``CYCLES_TOLERANCE`` of it (the same allowance as the
index-matched cross-validation, :mod:`harness.validate.cross_validation`).  The z-scores of
Cycles against the exact values are reported too: they show a bias far below the allowance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.model.params import LeafParams
from harness.physics.dielectric_slab import dielectric_slab
from harness.render.cache import RenderCache
from harness.render.cycles import MULTIPLE_SCATTERING, render_cycles_faces
from harness.render.dielectric_orders import dielectric_successive_orders
from harness.render.multiple_scattering import OrdersQuality
from harness.validate.cross_validation import CYCLES_SIGMAS, CYCLES_TOLERANCE

__all__ = [
    "FACES_COLUMNS",
    "POV_TOLERANCE",
    "FacesCrossValidation",
    "cross_validate_faces",
    "faces_grid",
]

#: Largest |POV-Ray - adding-doubling| accepted, R and T (unitless): the exact-solution budget
#: for scene components with dielectric faces.
POV_TOLERANCE = 0.005

FACES_COLUMNS = (
    "tau", "albedo", "g", "n",
    "R_ad", "T_ad",
    "R_pov", "T_pov",
    "R_cycles", "T_cycles", "R_cycles_se", "T_cycles_se",
    "orders", "truncation",
)

#: (optical thickness, albedo, g, index) of the full grid: leaf-like faces (n 1.33-1.55),
#: absorbing to nearly conservative, isotropic to forward scattering.
_GRID = (
    (0.5, 0.5, 0.0, 1.33),
    (1.0, 0.9, 0.5, 1.45),
    (1.0, 0.99, 0.0, 1.55),
    (2.0, 0.9, 0.3, 1.40),
    (4.0, 0.999, 0.5, 1.45),
    (2.0, 0.99, 0.8, 1.55),
)


def faces_grid(fast: bool = False) -> tuple[LeafParams, np.ndarray]:
    """The slabs (unit thickness) and their faces' indices; ``fast``: the first two."""
    rows = np.array(_GRID[:2] if fast else _GRID)
    tau, albedo, g, index = rows.T
    return LeafParams(sigma_a=tau * (1 - albedo), sigma_s=tau * albedo, g=g), index


@dataclass(frozen=True)
class FacesCrossValidation:
    """Every answer's R and T over a set of slabs with faces; arrays of shape (N,)."""

    params: LeafParams
    values: dict[str, np.ndarray]
    renders: int
    cycles_samples: int

    @property
    def pov_error(self) -> np.ndarray:
        """(N, 2) POV-Ray minus adding-doubling, R and T."""
        v = self.values
        return np.stack([v["R_pov"] - v["R_ad"], v["T_pov"] - v["T_ad"]], axis=1)

    @property
    def cycles_z(self) -> np.ndarray:
        """(N, 2) (Cycles - adding-doubling) / Cycles' standard error, R and T."""
        v = self.values
        return np.stack([(v[f"{q}_cycles"] - v[f"{q}_ad"]) / v[f"{q}_cycles_se"] for q in "RT"], axis=1)

    @property
    def cycles_error_ratio(self) -> np.ndarray:
        """(N, 2) |Cycles - adding-doubling| over the allowance CYCLES_SIGMAS SE + CYCLES_TOLERANCE."""
        v = self.values
        return np.stack([np.abs(v[f"{q}_cycles"] - v[f"{q}_ad"])
                         / (CYCLES_SIGMAS * v[f"{q}_cycles_se"] + CYCLES_TOLERANCE) for q in "RT"], axis=1)

    @property
    def passed(self) -> bool:
        return bool((np.abs(self.pov_error) <= POV_TOLERANCE).all() and (self.cycles_error_ratio <= 1).all())

    def rows(self) -> list[dict[str, float]]:
        return [{name: float(self.values[name][i]) for name in FACES_COLUMNS} for i in range(len(self.params))]


def cross_validate_faces(
    params: LeafParams,
    index,
    *,
    quality: OrdersQuality = OrdersQuality(),
    cache: RenderCache | None = None,
    cycles_samples: int = 2**18,
    seed: int = 1,
) -> FacesCrossValidation:
    """POV-Ray, Cycles and adding-doubling for ``params`` with faces of ``index`` (one per slab).

    Cycles renders one call per distinct index (its faces are one material).
    """
    index = np.broadcast_to(np.asarray(index, dtype=float), (len(params),))
    pov = dielectric_successive_orders(params, index, quality, cache=cache)
    tau = params.optical_thickness
    albedo = np.divide(params.sigma_s * params.thickness, tau, out=np.zeros_like(tau), where=tau > 0)
    exact_r, exact_t = np.empty(len(params)), np.empty(len(params))
    cycles = {name: np.empty(len(params)) for name in ("R_cycles", "T_cycles", "R_cycles_se", "T_cycles_se")}
    samples = 0
    for n in np.unique(index):
        at = np.flatnonzero(index == n)
        for i in at:  # iadpython solves one g at a time
            exact = dielectric_slab(tau[i:i + 1], albedo[i:i + 1], float(params.g[i]), float(n))
            exact_r[i], exact_t[i] = exact.reflectance[0], exact.transmittance[0]
        rendered = render_cycles_faces(params[at], float(n), samples=cycles_samples, seed=seed,
                                       volume_bounces=MULTIPLE_SCATTERING)
        cycles["R_cycles"][at], cycles["T_cycles"][at] = rendered.reflectance, rendered.transmittance
        cycles["R_cycles_se"][at], cycles["T_cycles_se"][at] = rendered.reflectance_se, rendered.transmittance_se
        samples = rendered.samples
    values = {
        "tau": tau, "albedo": albedo, "g": params.g, "n": index.copy(),
        "R_ad": exact_r, "T_ad": exact_t,
        "R_pov": pov.reflectance, "T_pov": pov.transmittance,
        **cycles,
        "orders": np.asarray(pov.orders, dtype=float), "truncation": np.asarray(pov.truncation, dtype=float),
    }
    return FacesCrossValidation(params, values, int(pov.renders), samples)
