"""The closed loop on leaves it was not developed on: scoring against known effects.

Two checks, both on spectra the fit model did not make:

* **Independent engines** (:mod:`harness.validate.synthetic_leaves`: iadpython
  adding-doubling slabs with dielectric boundaries, prosail's PROSPECT-D and
  PROSPECT-5), with known instrument effects in and out of the loop's library
  and null twins.  Each case's loop outcome is scored by :func:`score_case`: the
  effects it should add (:func:`expected_effects`), false claims, misses, and
  the verdict against the noise.
* **Sampling and smoothing** (:func:`stability_variants`): one leaf at 1, 2, 5
  and 10 nm, and after Gaussian bandpasses of 2-10 nm FWHM; a decision rule
  that does not depend on the instrument gives every variant the same physical
  effects and the same verdict.

What counts as right.  The physical effects of the library stand for leaf
structure: ``surface`` is present in a leaf with a refractive-index step at its
faces (every PROSPECT leaf; an iadpython slab with n > 1), ``two_layer`` in none
of these engines' leaves (homogeneous slabs, or plates of one material).  The
instrument effect ``bandpass`` (a Gaussian slit and a wavelength offset) is
present when the case has a bandpass or an offset.  Effects outside the library
(stray light, a reflectance gain) should end in "unexplained residual" and no
claim in their place.  A PROSPECT leaf is a pile of N plates whose scattering
comes from their faces: ``plate_stack`` is that structure, faces included, so on
a PROSPECT leaf it counts as ``surface`` and is no false claim
(:data:`ENGINE_STRUCTURES`); on an iadpython slab it is one.  A ``two_layer``
is a false claim everywhere.  The rate that matters most to an instrument's user
is that of instrument effects claimed on nulls (``false_instrument_nulls``).

Pure functions over typed results; :mod:`harness.report.generalisation` writes the tables.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from harness.loop.effects import bandpass
from harness.loop.runner import QUANTITIES, LeafInput, LeafLoop

__all__ = ["CaseOutcome", "expected_effects", "case_input", "score_case", "rates", "stability_variants",
           "synthetic_stability_leaves",
           "STABILITY_STEPS_NM", "STABILITY_FWHM_NM", "PHYSICAL_EFFECTS", "FACE_EFFECTS", "ENGINE_STRUCTURES",
           "STRUCTURES_WITH_FACES", "SIGNAL_BANDS", "claims", "signal_band"]

#: Physical (leaf-structure) effects of the library; the rest are instrument effects.
PHYSICAL_EFFECTS = ("surface", "two_layer", "dielectric_faces", "plate_stack")
#: Effects that are the right answer to an index step at the faces: PROSPECT's plate
#: interfaces or the exact faces; scored as ``surface``.
FACE_EFFECTS = ("surface", "dielectric_faces")
#: Structure effects that are an engine's own structure: no false claim on its leaves.
ENGINE_STRUCTURES = {"prospect-d": ("plate_stack",), "prospect-5": ("plate_stack",)}
#: Structures that hold faces of their own: they answer an index step at the faces too.
STRUCTURES_WITH_FACES = ("plate_stack",)
#: Bands of the in-library instrument effects' chi^2 in noise units (lower edges): detection is
#: read per band, a power curve; decades, chosen before any rate was seen.
SIGNAL_BANDS = (0.0, 100.0, 1000.0)
#: Sampling steps (nm) and bandpass FWHMs (nm, sampled at 5 nm) of the stability check.
STABILITY_STEPS_NM = (1.0, 2.0, 5.0, 10.0)
STABILITY_FWHM_NM = (2.0, 6.0, 10.0)
_TRUTH_FIELDS = {q: spec[0] for q, spec in QUANTITIES.items()}  # Cab -> chlorophyll, ...


def expected_effects(case) -> tuple[str, ...]:
    """The library effects a right answer adds to the declared base for ``case`` (module docstring)."""
    out = []
    if case.engine != "iadpython" or float(case.truth.get("n", 1.0)) > 1.0:
        out.append("surface")
    if {"bandpass", "offset"} & set(case.effects):
        out.append("bandpass")
    return tuple(out)


def claims(added) -> tuple[str, ...]:
    """What the effects ``added`` claim: the face effects as ``surface``, a structure with
    faces as ``surface`` and itself, the rest as themselves (in order, once each)."""
    out = []
    for effect in added:
        if effect in FACE_EFFECTS:
            out.append("surface")
        elif effect in STRUCTURES_WITH_FACES:
            out += ["surface", effect]
        else:
            out.append(effect)
    return tuple(dict.fromkeys(out))


def case_input(case) -> LeafInput:
    """A synthetic case as the loop's input; its noise sigma stands in for replicate standard errors."""
    truth = {q: float(case.truth[f]) if f in case.truth else None for q, f in _TRUTH_FIELDS.items()}
    sigma = np.asarray(case.noise_sigma, dtype=float)
    return LeafInput(case.name, np.asarray(case.wavelength_nm, float), np.asarray(case.reflectance, float),
                     np.asarray(case.transmittance, float), truth, sigma, sigma)


def synthetic_stability_leaves(count: int, seed: int = 0) -> list[LeafInput]:
    """``count`` iadpython leaves at 1 nm (noise 0.001) for :func:`stability_variants` where no
    measured leaves are given: leaf k is drawn from ``default_rng(seed + 1)`` and its noise seeded
    ``seed + k``, so each leaf is the same whatever ``count`` is."""
    from harness.validate.synthetic_leaves import Instrument, draw_leaf, make_case

    rng = np.random.default_rng(seed + 1)
    return [case_input(make_case(f"iadpython-1nm-{k}", "iadpython", draw_leaf("iadpython", rng),
                                 Instrument(step_nm=1.0), seed + k, f"iadpython-1nm-{k}"))
            for k in range(count)]


@dataclass(frozen=True)
class CaseOutcome:
    """One case through the loop, scored.  ``retrieved``/``anchor``: {Cab, Car, EWT, LMA} of the
    final fit and of the PROSPECT-D anchor; ``truth``: the case's (units of :data:`QUANTITIES`)."""

    name: str
    engine: str
    effects: tuple[str, ...]
    in_library: bool
    expected: tuple[str, ...]
    added: tuple[str, ...]
    false_claims: tuple[str, ...]
    missed: tuple[str, ...]
    verdict: str
    ratio: float
    where: str
    g_true: float
    g_fit: float
    truth: Mapping[str, float | None]
    retrieved: Mapping[str, float]
    anchor: Mapping[str, float]
    seconds: float
    branches: str = "-"  # LoopResult.branch_summary: each structure's final effects and BIC
    prospect5_weight: float = float("nan")  # the final fit's coefficient_blend weight (NaN: not fitted)
    #: chi^2 of the case's in-library instrument effects in noise units
    #: (:func:`harness.validate.synthetic_leaves.instrument_signal`; 0 without one)
    instrument_signal: float = 0.0

    @property
    def null(self) -> bool:
        return not self.effects


def score_case(case, result: LeafLoop) -> CaseOutcome:
    """Score the loop's outcome ``result`` on ``case`` against :func:`expected_effects`."""
    expected = expected_effects(case)
    added = claims(result.loop.added)
    allowed = expected + ENGINE_STRUCTURES.get(case.engine, ())
    leaf = result.loop.final.leaf
    anchor = {q: float("nan") for q in QUANTITIES}
    if result.anchor is not None:
        anchor = {q: float(result.anchor.values[spec[1]]) for q, spec in QUANTITIES.items()}
    v = result.loop.verdict
    return CaseOutcome(
        case.name, case.engine, tuple(case.effects), bool(case.in_library), expected, added,
        tuple(e for e in added if e not in allowed), tuple(e for e in expected if e not in added),
        v.label, float(v.ratio), v.where, float(case.truth.get("g", float("nan"))), float(leaf.g),
        dict(result.leaf.truth), {q: float(getattr(leaf, f)) for q, f in _TRUTH_FIELDS.items()}, anchor,
        float(result.seconds), result.loop.branch_summary(),
        float(result.loop.final.effect_params.get("coefficient_blend.prospect5_weight", float("nan"))),
        float(case.instrument_signal))


def signal_band(chi2: float) -> str:
    """The :data:`SIGNAL_BANDS` band of an instrument signal ``chi2``, as a label ("100-1000")."""
    edges = SIGNAL_BANDS + (float("inf"),)
    k = max(i for i, low in enumerate(SIGNAL_BANDS) if chi2 >= low)
    return f"{edges[k]:g}-{edges[k + 1]:g}" if np.isfinite(edges[k + 1]) else f">= {edges[k]:g}"


def rates(outcomes: Sequence[CaseOutcome]) -> dict[str, float]:
    """The suite's rates (fractions; NaN where a group is empty).

    ``false_claim_nulls``: nulls with any false claim; ``false_claim_all``: cases with
    any; ``false_instrument_nulls``: nulls given an instrument effect (``bandpass``),
    the claim a spectroscopist acts on, apart from the physical effects that stand in
    for structure the engine has and the library lacks; ``instrument_detection``: in-library instrument effects found (``bandpass``
    added where expected); ``surface_detection``; ``explained_in_library``: in-library
    cases (nulls included) whose final residual is within the verdict ratio;
    ``unexplained_out_of_library``: out-of-library cases given "unexplained residual".
    """
    def share(items, test):
        items = list(items)
        return float(np.mean([bool(test(o)) for o in items])) if items else float("nan")

    return {
        "cases": float(len(outcomes)),
        "nulls": float(sum(o.null for o in outcomes)),
        "false_claim_nulls": share((o for o in outcomes if o.null), lambda o: o.false_claims),
        "false_claim_all": share(outcomes, lambda o: o.false_claims),
        "false_instrument_nulls": share((o for o in outcomes if o.null), lambda o: "bandpass" in o.false_claims),
        "instrument_detection": share((o for o in outcomes if "bandpass" in o.expected), lambda o: "bandpass" in o.added),
        "surface_detection": share((o for o in outcomes if "surface" in o.expected), lambda o: "surface" in o.added),
        "explained_in_library": share((o for o in outcomes if o.in_library), lambda o: o.verdict.startswith("explained")),
        "unexplained_out_of_library": share((o for o in outcomes if not o.in_library),
                                            lambda o: not o.verdict.startswith("explained")),
        "median_ratio_in_library": float(np.median([o.ratio for o in outcomes if o.in_library]))
        if any(o.in_library for o in outcomes) else float("nan"),
    }


def stability_variants(leaf: LeafInput) -> list[tuple[str, LeafInput]]:
    """``leaf`` (a 1 nm spectrum) resampled to :data:`STABILITY_STEPS_NM` and smoothed by
    :data:`STABILITY_FWHM_NM` Gaussian bandpasses (then sampled at 5 nm).

    Returns
    -------
    list of (label, LeafInput)
        Labels ``"step 1 nm"``, ..., ``"bandpass 6 nm"``; every variant on whole nm, so one
        loop configuration with a 1 nm step fits each on its own grid.
    """
    wl = np.asarray(leaf.wavelength_nm, dtype=float)
    ok = np.isfinite(leaf.reflectance) & np.isfinite(leaf.transmittance)
    if np.any(np.abs(np.diff(wl[ok]) - 1.0) > 1e-9) or np.any(np.abs(wl - np.rint(wl)) > 1e-9):
        raise ValueError(f"{leaf.sample_id}: the stability check needs a contiguous 1 nm spectrum")
    grid, r, t = wl[ok], leaf.reflectance[ok], leaf.transmittance[ok]
    out = []
    for step in STABILITY_STEPS_NM:
        keep = np.abs((grid - grid[0]) / step - np.rint((grid - grid[0]) / step)) < 1e-9
        out.append((f"step {step:g} nm", LeafInput(leaf.sample_id, grid[keep], r[keep], t[keep], leaf.truth)))
    coarse = grid[(np.abs((grid - grid[0]) / 5.0 - np.rint((grid - grid[0]) / 5.0)) < 1e-9)]
    for fwhm in STABILITY_FWHM_NM:
        out.append((f"bandpass {fwhm:g} nm", LeafInput(leaf.sample_id, coarse, bandpass(r, grid, coarse, fwhm, 0.0),
                                                      bandpass(t, grid, coarse, fwhm, 0.0), leaf.truth)))
    return out
