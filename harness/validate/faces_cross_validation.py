"""Cross-renderer validation of leaves with dielectric faces, one layer or two.

Three answers for the same leaf, all for a beam along the normal and a hemispherical
detector (an integrating sphere): a slab (sigma_a, sigma_s, g, d), or two stacked
layers of the same g, whose outer faces are an index step n against air:

* POV-Ray with the faces as geometry inside its transport
  (:func:`harness.render.dielectric_orders.dielectric_successive_orders`: refraction,
  Fresnel reflection and total internal reflection at every face, successive orders;
  two layers with no index step between them);
* Blender Cycles with a smooth Glass BSDF on the leaf's box (two boxes, open where they
  meet), by reciprocity under a uniform sky (:func:`harness.render.cycles.render_cycles_faces`),
  with its Monte Carlo standard error;
* the exact value where one exists: adding-doubling with Fresnel boundaries (iadpython's
  ``Sample(n=...)``, :func:`harness.physics.dielectric_slab.dielectric_slab`) for a slab, and
  for two equal layers (which are that slab); the exact adding of the layers' matrices
  (:func:`harness.physics.adding_doubling.stacked_slabs_fluxes`) for two layers at n = 1.
  Two unequal layers with faces have none here: POV-Ray and Cycles are checked against
  each other.

Agreement criteria: POV-Ray within :data:`POV_TOLERANCE` of the exact value (the budget the
scene components are held to against exact solutions); Cycles within ``CYCLES_SIGMAS``
standard errors plus ``CYCLES_TOLERANCE`` of it, and of POV-Ray where there is no exact value
(the allowance of the index-matched cross-validation, :mod:`harness.validate.cross_validation`,
which also covers POV-Ray's own error).  Reported beside them: Cycles against the exact
values in standard errors, and within :data:`CYCLES_FACES_BUDGET` (its measured error budget,
``4 SE + 0.001``: tests/test_cycles.py), which is far tighter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.model.params import LeafParams
from harness.physics.adding_doubling import stacked_slabs_fluxes
from harness.physics.dielectric_slab import dielectric_slab
from harness.render.cache import RenderCache
from harness.render.cycles import MULTIPLE_SCATTERING, render_cycles_faces
from harness.render.dielectric_orders import dielectric_successive_orders
from harness.render.multiple_scattering import OrdersQuality
from harness.validate.cross_validation import CYCLES_SIGMAS, CYCLES_TOLERANCE

__all__ = [
    "CYCLES_FACES_BUDGET",
    "FACES_COLUMNS",
    "POV_TOLERANCE",
    "FacesCrossValidation",
    "FacesLeaves",
    "cross_validate_faces",
    "faces_grid",
]

#: Largest |POV-Ray - exact| accepted, R and T (unitless): the exact-solution budget for
#: scene components with dielectric faces.
POV_TOLERANCE = 0.005
#: (standard errors, absolute) of Cycles' measured error budget against exact values with
#: faces: the statistical 4 SE and a systematic 0.001 not ruled out (tests/test_cycles.py).
CYCLES_FACES_BUDGET = (4.0, 0.001)

FACES_COLUMNS = (
    "tau", "albedo", "g", "n", "layers", "upper_absorption_share", "upper_scattering_share",
    "R_exact", "T_exact",
    "R_pov", "T_pov",
    "R_cycles", "T_cycles", "R_cycles_se", "T_cycles_se",
    "orders", "truncation",
)

#: (optical thickness, albedo, g, index) of the full grid's slabs: leaf-like faces (n 1.33-1.55),
#: absorbing to nearly conservative, isotropic to forward scattering.
_SLABS = (
    (0.5, 0.5, 0.0, 1.33),
    (1.0, 0.9, 0.5, 1.45),
    (1.0, 0.99, 0.0, 1.55),
    (2.0, 0.9, 0.3, 1.40),
    (4.0, 0.999, 0.5, 1.45),
    (2.0, 0.99, 0.8, 1.55),
)
#: (whole leaf's absorption and scattering depth, the upper layer's shares of each, g, index)
#: of the two-layer leaves: absorption mostly on top at n 1 (an exact reference), two equal
#: halves at n 1.45 (the slab), and absorption below at n 1.45 (POV-Ray against Cycles).
_LAYERED = (
    (0.05, 3.0, 0.8, 0.3, 0.5, 1.0),
    (0.1, 1.9, 0.5, 0.5, 0.5, 1.45),
    (0.3, 3.0, 0.2, 0.7, 0.5, 1.45),
)


@dataclass(frozen=True)
class FacesLeaves:
    """Leaves with faces: the slabs (the upper layers), the lower layers (None for a slab)
    and the faces' indices, each of one group: all slabs, or all two-layer leaves."""

    upper: LeafParams
    lower: LeafParams | None
    index: np.ndarray


def faces_grid(fast: bool = False) -> list[FacesLeaves]:
    """The slabs and the two-layer leaves (unit thickness per layer); ``fast``: two slabs and
    the two equal layers."""
    slabs = np.array(_SLABS[:2] if fast else _SLABS)
    tau, albedo, g, index = slabs.T
    groups = [FacesLeaves(LeafParams(sigma_a=tau * (1 - albedo), sigma_s=tau * albedo, g=g), None, index)]
    layered = np.array(_LAYERED[1:2] if fast else _LAYERED)
    tau_a, tau_s, fa, fs, g, index = layered.T
    groups.append(FacesLeaves(LeafParams(fa * tau_a, fs * tau_s, g),
                              LeafParams((1 - fa) * tau_a, (1 - fs) * tau_s, g), index))
    return groups


@dataclass(frozen=True)
class FacesCrossValidation:
    """Every answer's R and T over a set of leaves with faces; arrays of shape (N,)."""

    values: dict[str, np.ndarray]
    renders: int
    cycles_samples: int

    @property
    def exact(self) -> np.ndarray:
        """(N,) where an exact value exists."""
        return np.isfinite(self.values["R_exact"])

    @property
    def pov_error(self) -> np.ndarray:
        """(N, 2) POV-Ray minus the exact value, R and T (NaN where there is none)."""
        v = self.values
        return np.stack([v["R_pov"] - v["R_exact"], v["T_pov"] - v["T_exact"]], axis=1)

    def _against(self, reference: str) -> tuple[np.ndarray, np.ndarray]:
        v = self.values
        diff = np.stack([v[f"{q}_cycles"] - v[f"{q}_{reference}"] for q in "RT"], axis=1)
        se = np.stack([v[f"{q}_cycles_se"] for q in "RT"], axis=1)
        return diff, se

    @property
    def cycles_z(self) -> np.ndarray:
        """(N, 2) (Cycles - exact) / Cycles' standard error (NaN where there is no exact value)."""
        diff, se = self._against("exact")
        return diff / se

    @property
    def cycles_error_ratio(self) -> np.ndarray:
        """(N, 2) |Cycles - reference| over CYCLES_SIGMAS SE + CYCLES_TOLERANCE; the reference is the
        exact value, or POV-Ray where there is none."""
        exact_diff, se = self._against("exact")
        pov_diff, _ = self._against("pov")
        diff = np.where(self.exact[:, None], exact_diff, pov_diff)
        return np.abs(diff) / (CYCLES_SIGMAS * se + CYCLES_TOLERANCE)

    @property
    def within_cycles_budget(self) -> np.ndarray:
        """(N, 2) |Cycles - exact| within CYCLES_FACES_BUDGET (True where there is no exact value)."""
        diff, se = self._against("exact")
        sigmas, bias = CYCLES_FACES_BUDGET
        return ~self.exact[:, None] | (np.abs(diff) <= sigmas * se + bias)

    @property
    def passed(self) -> bool:
        pov = np.abs(self.pov_error[self.exact])
        return bool((pov <= POV_TOLERANCE).all() and (self.cycles_error_ratio <= 1).all())

    def rows(self) -> list[dict[str, float]]:
        return [{name: float(self.values[name][i]) for name in FACES_COLUMNS} for i in range(self.values["tau"].size)]


def _exact(leaves: FacesLeaves) -> np.ndarray:
    """(N, 2) exact R and T, NaN where none is computed here (module docstring)."""
    out = np.full((len(leaves.upper), 2), np.nan)
    for i in range(len(leaves.upper)):
        up, n, g = leaves.upper[i], float(leaves.index[i]), float(leaves.upper.g[i])
        if leaves.lower is None:
            e = dielectric_slab(up.optical_thickness, up.albedo, g, n)
            out[i] = e.reflectance[0], e.transmittance[0]
            continue
        low = leaves.lower[i]
        if n == 1.0:
            out[i] = stacked_slabs_fluxes(g, [[up.optical_thickness[0], low.optical_thickness[0]]],
                                          [[up.albedo[0], low.albedo[0]]])[0]
        elif np.allclose([up.sigma_a[0] * up.thickness[0], up.sigma_s[0] * up.thickness[0]],
                         [low.sigma_a[0] * low.thickness[0], low.sigma_s[0] * low.thickness[0]], rtol=1e-12, atol=0.0):
            e = dielectric_slab(up.optical_thickness + low.optical_thickness, up.albedo, g, n)
            out[i] = e.reflectance[0], e.transmittance[0]
    return out


def cross_validate_faces(
    groups: list[FacesLeaves],
    *,
    quality: OrdersQuality = OrdersQuality(),
    cache: RenderCache | None = None,
    cycles_samples: int = 2**18,
    seed: int = 1,
) -> FacesCrossValidation:
    """POV-Ray, Cycles and the exact values (where they exist) for every leaf of ``groups``.

    Cycles renders one call per group and distinct index (its faces are one material).
    """
    columns: dict[str, list] = {name: [] for name in FACES_COLUMNS}
    renders, samples = 0, 0
    for leaves in groups:
        up, low = leaves.upper, leaves.lower
        pov = dielectric_successive_orders(up, leaves.index, quality, lower_layer=low, cache=cache)
        renders += int(pov.renders)
        cycles = np.empty((len(up), 4))
        for n in np.unique(leaves.index):
            at = np.flatnonzero(leaves.index == n)
            rendered = render_cycles_faces(up[at], float(n), lower_layer=None if low is None else low[at],
                                           samples=cycles_samples, seed=seed, volume_bounces=MULTIPLE_SCATTERING)
            cycles[at] = np.stack([rendered.reflectance, rendered.transmittance, rendered.reflectance_se,
                                   rendered.transmittance_se], axis=1)
            samples = rendered.samples
        depth_a = up.sigma_a * up.thickness + (0.0 if low is None else low.sigma_a * low.thickness)
        depth_s = up.sigma_s * up.thickness + (0.0 if low is None else low.sigma_s * low.thickness)
        tau = depth_a + depth_s
        exact = _exact(leaves)
        values = {
            "tau": tau, "albedo": depth_s / tau, "g": up.g, "n": leaves.index,
            "layers": np.full(len(up), 1.0 if low is None else 2.0),
            "upper_absorption_share": up.sigma_a * up.thickness / np.where(depth_a > 0, depth_a, 1.0),
            "upper_scattering_share": up.sigma_s * up.thickness / np.where(depth_s > 0, depth_s, 1.0),
            "R_exact": exact[:, 0], "T_exact": exact[:, 1],
            "R_pov": pov.reflectance, "T_pov": pov.transmittance,
            "R_cycles": cycles[:, 0], "T_cycles": cycles[:, 1],
            "R_cycles_se": cycles[:, 2], "T_cycles_se": cycles[:, 3],
            "orders": np.asarray(pov.orders, dtype=float), "truncation": np.asarray(pov.truncation, dtype=float),
        }
        for name in FACES_COLUMNS:
            columns[name].append(np.asarray(values[name], dtype=float))
    return FacesCrossValidation({k: np.concatenate(v) for k, v in columns.items()}, renders, samples)
