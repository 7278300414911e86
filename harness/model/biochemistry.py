"""A spectrally constrained leaf: a few concentrations and structure numbers -> slab per wavelength.

The HyperBlend slab has three free numbers per wavelength (absorption, scattering,
anisotropy); 2051 wavelengths make 6000 unknowns for 4100 measurements.  Here
they are tied together by physics, PROSPECT-style:

* absorption optical depth of the whole leaf (unitless)::

      tau_a(lambda) = sum_i C_i K_i(lambda)

  with the PROSPECT-D specific absorption coefficients K_i
  (:mod:`harness.model.prospect_coefficients`, Féret et al. 2017) and the per-area
  concentrations C_i of :class:`LeafBiochemistry` (chlorophyll a+b, carotenoids,
  anthocyanins [ug/cm2], brown pigments [arbitrary], equivalent water thickness
  [cm = g/cm2], dry matter [g/cm2]).  Unlike PROSPECT nothing is divided by a
  plate number N: the slab holds the whole leaf.
* scattering optical depth, shared by all wavelengths, constant or a power law::

      tau_s(lambda) = scattering * (lambda / 800 nm) ** (-scattering_exponent)

* Henyey-Greenstein anisotropy ``g`` (one number for the leaf).
* thickness ``d`` of the slab.  For a homogeneous plane-parallel slab R and T
  depend on the optical depths only, so ``d`` is not identifiable from R and T:
  the slab is written with ``sigma = tau / d`` and ``thickness = d`` so that its
  optical depths do not depend on ``d`` (default 1, fixed in fits).

``g`` is nearly degenerate with ``scattering`` for hemispherical fluxes of an
optically thick slab (similarity: the reduced scattering ``(1 - g) tau_s``
decides most of R and T), but not for the thin, weakly absorbing slab of a leaf
in the near infrared, where the share of forward-scattered light sets T / R.
The declared model holds g at 0.5 (:data:`DEFAULT_FREE`); a leaf made with
another g then leaves a mismatch that the closed loop can absorb with a
spurious effect, so the adaptive model fits g in [0, 0.95] (:data:`FREE_G`),
read from slab tables interpolated in g
(:mod:`harness.physics.asymmetry_interpolation`).  The thickness is never free:
it cannot change R or T at fixed optical depths.

:func:`leaf_params` returns a :class:`harness.model.params.LeafParams` with one slab per
wavelength, the input of every slab model (:mod:`harness.loop.effects`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from harness.model.params import MAX_OPTICAL_THICKNESS, LeafParams
from harness.model.prospect_coefficients import CONSTITUENTS, ProspectCoefficients, read_prospect_d

__all__ = [
    "ANGERS_COLUMNS",
    "BOUNDS",
    "DEFAULT_FREE",
    "DEPTH_FIELDS",
    "FREE_G",
    "LeafBiochemistry",
    "REFERENCE_WAVELENGTH_NM",
    "SCALES",
    "SCATTERING_FIELDS",
    "absorption_depth",
    "angers_truth",
    "leaf_params",
    "optical_depths",
    "scattering_depth",
    "slab_from_depths",
]

#: Reference wavelength of the scattering power law, nm.
REFERENCE_WAVELENGTH_NM = 800.0

#: Field -> (lower, upper) bound used by fits, in the field's unit.
BOUNDS = {
    "chlorophyll": (0.0, 150.0),      # ug/cm2
    "carotenoids": (0.0, 40.0),       # ug/cm2
    "anthocyanins": (0.0, 20.0),      # ug/cm2
    "brown": (0.0, 4.0),              # arbitrary
    "water": (0.0, 0.08),             # cm (g/cm2)
    "dry_matter": (0.0, 0.04),        # g/cm2
    "scattering": (0.05, 15.0),       # optical depth at 800 nm, unitless
    "scattering_exponent": (-4.0, 4.0),  # unitless
    "g": (0.0, 0.95),                 # unitless: leaves scatter forward; the slab tables' range
    "thickness": (1e-3, 1e3),         # any length unit
}
#: The fields that set tau_s(lambda) (:func:`scattering_depth`), and every field that sets an
#: optical depth: the concentrations set tau_a(lambda) (:func:`absorption_depth`).  g and the
#: thickness act on the slab, not on its depths.
SCATTERING_FIELDS = ("scattering", "scattering_exponent")
DEPTH_FIELDS = frozenset(CONSTITUENTS) | frozenset(SCATTERING_FIELDS)
#: Fields a fit varies by default; the rest stay at their given value.
DEFAULT_FREE = ("chlorophyll", "carotenoids", "anthocyanins", "brown", "water", "dry_matter",
                "scattering", "scattering_exponent")
#: The adaptive model's fitted fields: g as well (the effects' held parameters are named
#: in :data:`harness.loop.closed_loop.ADAPTIVE_FREE`).
FREE_G = DEFAULT_FREE + ("g",)
#: Typical magnitudes, used to scale the fit's variables.
SCALES = {
    "chlorophyll": 30.0, "carotenoids": 8.0, "anthocyanins": 2.0, "brown": 0.3, "water": 0.01,
    "dry_matter": 0.005, "scattering": 3.0, "scattering_exponent": 0.5, "g": 0.3, "thickness": 1.0,
}
#: ANGERS metadata column for each concentration (none for anthocyanins/brown pigments).
ANGERS_COLUMNS = {
    "chlorophyll": "leaf_chltot_per_area",
    "carotenoids": "leaf_cartot_per_area",
    "water": "leaf_water_thickness",
    "dry_matter": "leaf_mass_per_area",
}


@dataclass(frozen=True)
class LeafBiochemistry:
    """Concentrations and structure of one leaf (units in :data:`BOUNDS`' comments).

    chlorophyll, carotenoids, anthocyanins : ug/cm2.  brown : arbitrary (PROSPECT Cbrown).
    water : equivalent water thickness, cm (= g/cm2).  dry_matter : leaf mass per area, g/cm2.
    scattering : scattering optical depth at 800 nm.  scattering_exponent : power-law exponent
    (0: the same scattering at every wavelength).  g : Henyey-Greenstein asymmetry.
    thickness : slab thickness (not identifiable; see the module docstring).
    """

    chlorophyll: float = 40.0
    carotenoids: float = 8.0
    anthocyanins: float = 0.5
    brown: float = 0.0
    water: float = 0.012
    dry_matter: float = 0.005
    scattering: float = 3.0
    scattering_exponent: float = 0.0
    g: float = 0.5
    thickness: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not np.isfinite(float(value)):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
            lo, hi = BOUNDS[f.name]
            if not lo <= float(value) <= hi:
                raise ValueError(f"{f.name} = {value!r} outside its bounds [{lo}, {hi}]")
            object.__setattr__(self, f.name, float(value))

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def replace(self, **changes) -> "LeafBiochemistry":
        return replace(self, **changes)

    def concentrations(self) -> np.ndarray:
        """The six concentrations in :data:`harness.model.prospect_coefficients.CONSTITUENTS` order."""
        return np.array([getattr(self, name) for name in CONSTITUENTS])


def absorption_depth(leaf: LeafBiochemistry, coefficients: ProspectCoefficients) -> np.ndarray:
    """tau_a(lambda) = sum_i C_i K_i(lambda) on the table's wavelengths (unitless)."""
    return coefficients.matrix() @ leaf.concentrations()


def scattering_depth(leaf: LeafBiochemistry, wavelength_nm) -> np.ndarray:
    """tau_s(lambda) = scattering (lambda / 800 nm)^-exponent (unitless)."""
    wl = np.asarray(wavelength_nm, dtype=float)
    return leaf.scattering * (wl / REFERENCE_WAVELENGTH_NM) ** (-leaf.scattering_exponent)


def optical_depths(leaf: LeafBiochemistry, coefficients: ProspectCoefficients | None = None):
    """(tau_a, tau_s) on the coefficient table's wavelengths, unitless."""
    coefficients = coefficients or read_prospect_d()
    return absorption_depth(leaf, coefficients), scattering_depth(leaf, coefficients.wavelength_nm)


def slab_from_depths(tau_a, tau_s, g: float, thickness: float = 1.0) -> LeafParams:
    """LeafParams of optical depths ``tau_a``, ``tau_s`` at thickness ``d``.

    :class:`LeafParams` refuses an optical depth above
    :data:`harness.model.params.MAX_OPTICAL_THICKNESS` (20).  A slab that thick is
    capped at 20 keeping its albedo: for the leaves here that happens only where
    absorption dominates (tau_a > 20 - tau_s, albedo < 0.5 for tau_s < 10), where
    the transmittance is below 1e-8 and the reflectance of a tau = 20 slab equals
    the semi-infinite one to far below measurement noise.
    """
    tau_a = np.asarray(tau_a, dtype=float)
    tau_s = np.broadcast_to(np.asarray(tau_s, dtype=float), tau_a.shape)
    tau = tau_a + tau_s
    cap = MAX_OPTICAL_THICKNESS * (1.0 - 1e-12)  # below the bound after rounding
    factor = np.minimum(1.0, cap / np.maximum(tau, 1e-300))
    d = float(thickness)
    return LeafParams(sigma_a=tau_a * factor / d, sigma_s=tau_s * factor / d, g=g, thickness=d)


def leaf_params(leaf: LeafBiochemistry, coefficients: ProspectCoefficients | None = None) -> LeafParams:
    """One slab per wavelength of ``coefficients`` (default: the whole PROSPECT-D table)."""
    tau_a, tau_s = optical_depths(leaf, coefficients)
    return slab_from_depths(tau_a, tau_s, leaf.g, leaf.thickness)


def angers_truth(metadata) -> dict[str, float | None]:
    """Measured concentrations of an ANGERS leaf in this module's field names and units."""
    out = {}
    for name, column in ANGERS_COLUMNS.items():
        value = metadata.get(column)
        out[name] = None if value is None else float(value)
    return out
