"""Cross-renderer validation of the multiple-scattering slab.

Four answers for the same physical slab (sigma_a, sigma_s, g, d):

* POV-Ray, single scattering (its media as they are), nadir detector;
* POV-Ray with the successive orders of :mod:`harness.render.multiple_scattering`,
  nadir and hemispherical detectors;
* adding-doubling (:mod:`harness.physics.adding_doubling`, iadpython), hemispherical,
  and nadir where it converges (|g| <~ 0.7);
* Blender Cycles (:mod:`harness.render.cycles`), nadir, with its Monte Carlo standard
  error.

Agreement criteria: POV-Ray multiple scattering within ``AD_TOLERANCE``
of adding-doubling in the same (hemispherical) detector geometry, and within
``CYCLES_SIGMAS`` standard errors plus ``CYCLES_TOLERANCE`` of Cycles (nadir).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.physics.adding_doubling import slab_adding_doubling, slab_nadir_adding_doubling
from harness.render.cache import RenderCache
from harness.render.cycles import MULTIPLE_SCATTERING, render_cycles
from harness.render.forward import forward
from harness.render.multiple_scattering import OrdersQuality, successive_orders
from harness.model.params import LeafParams
from harness.progress import NO_PROGRESS, Progress

__all__ = [
    "AD_TOLERANCE",
    "COLUMNS",
    "CYCLES_SIGMAS",
    "CYCLES_TOLERANCE",
    "CrossValidation",
    "cross_validate",
    "crossval_grid",
]

AD_TOLERANCE = 0.005
CYCLES_SIGMAS = 3.0
CYCLES_TOLERANCE = 0.005

COLUMNS = (
    "tau", "albedo", "g",
    "R_pov_single", "T_pov_single",
    "R_pov_multiple", "T_pov_multiple",
    "R_cycles", "T_cycles", "R_cycles_se", "T_cycles_se",
    "R_ad_nadir", "T_ad_nadir",
    "R_pov_hemispherical", "T_pov_hemispherical",
    "R_ad_hemispherical", "T_ad_hemispherical",
    "R_geometric_tail", "T_geometric_tail",
    "orders", "truncation",
)


def crossval_grid(fast: bool = False) -> LeafParams:
    """The cross-validation grid: albedo 0.3-0.999, optical thickness 0.1-20, g 0-0.9 (unit thickness).

    ``fast`` is the subset the test command renders (two of each).
    """
    if fast:
        taus, albedos, gs = [0.1, 2.0], [0.5, 0.99], [0.0, 0.9]
    else:
        taus, albedos, gs = [0.1, 1.0, 5.0, 20.0], [0.3, 0.9, 0.99, 0.999], [0.0, 0.5, 0.9]
    tau, albedo, g = (a.ravel() for a in np.meshgrid(taus, albedos, gs, indexing="ij"))
    return LeafParams(sigma_a=tau * (1 - albedo), sigma_s=tau * albedo, g=g)


@dataclass(frozen=True)
class CrossValidation:
    """Every renderer's R and T over a set of slabs; arrays of shape (N,)."""

    params: LeafParams
    values: dict[str, np.ndarray]
    renders: int
    cycles_samples: int

    @property
    def ad_error(self) -> np.ndarray:
        """(N, 2) POV-Ray multiple minus adding-doubling, hemispherical R and T."""
        v = self.values
        return np.stack([v["R_pov_hemispherical"] - v["R_ad_hemispherical"],
                         v["T_pov_hemispherical"] - v["T_ad_hemispherical"]], axis=1)

    @property
    def cycles_error_ratio(self) -> np.ndarray:
        """(N, 2) |POV-Ray multiple - Cycles| over the allowance 3 SE + 0.005 (nadir)."""
        v = self.values
        ratios = []
        for q in "RT":
            allowance = CYCLES_SIGMAS * v[f"{q}_cycles_se"] + CYCLES_TOLERANCE
            ratios.append(np.abs(v[f"{q}_pov_multiple"] - v[f"{q}_cycles"]) / allowance)
        return np.stack(ratios, axis=1)

    @property
    def passed(self) -> bool:
        return bool((np.abs(self.ad_error) <= AD_TOLERANCE).all() and (self.cycles_error_ratio <= 1).all())

    def rows(self) -> list[dict[str, float]]:
        return [{name: float(self.values[name][i]) for name in COLUMNS} for i in range(len(self.params))]


def cross_validate(
    params: LeafParams,
    *,
    quality: OrdersQuality = OrdersQuality(),
    cache: RenderCache | None = None,
    cycles_samples: int = 65536,
    seed: int = 1,
    progress: Progress = NO_PROGRESS,
) -> CrossValidation:
    """Render and compute all four answers for ``params``."""
    single = forward(params, cache=cache)
    orders = successive_orders(params, quality, cache=cache, progress=progress)
    cycles = render_cycles(params, samples=cycles_samples, seed=seed, volume_bounces=MULTIPLE_SCATTERING)
    hemispherical = slab_adding_doubling(params)
    nadir = slab_nadir_adding_doubling(params)
    tau = params.optical_thickness
    values = {
        "tau": tau,
        "albedo": np.divide(params.sigma_s * params.thickness, tau, out=np.zeros_like(tau), where=tau > 0),
        "g": params.g,
        "R_pov_single": single.reflectance,
        "T_pov_single": single.transmittance,
        "R_pov_multiple": single.reflectance + orders.nadir.reflectance,
        "T_pov_multiple": single.transmittance + orders.nadir.transmittance,
        "R_cycles": cycles.reflectance,
        "T_cycles": cycles.transmittance,
        "R_cycles_se": cycles.reflectance_se,
        "T_cycles_se": cycles.transmittance_se,
        "R_ad_nadir": nadir.reflectance,
        "T_ad_nadir": nadir.transmittance,
        "R_pov_hemispherical": orders.hemispherical.reflectance,
        "T_pov_hemispherical": orders.hemispherical.transmittance,
        "R_ad_hemispherical": hemispherical.reflectance,
        "T_ad_hemispherical": hemispherical.transmittance,
        "R_geometric_tail": orders.geometric_tail.reflectance,
        "T_geometric_tail": orders.geometric_tail.transmittance,
        "orders": orders.orders.astype(float),
        "truncation": orders.truncation,
    }
    return CrossValidation(params, values, len(single.renders) + orders.renders, cycles.samples)
