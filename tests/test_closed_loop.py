"""The closed loop: fit, diagnosis, scoring, and the synthetic 'undeclared effect' suite.

``CASES`` defines the suite (>= 20 cases): a leaf is simulated with effects that
the fit is not told about (``truth`` minus ``base``), realistic noise is added
(white plus spectrally correlated), and the loop must find exactly the undeclared
effects.  ``scripts/undeclared_effects.py`` runs all of them and prints the
detection, false-claim and unexplained rates; the tests run a fast subset.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from harness.model.biochemistry import FREE_G, LeafBiochemistry, angers_truth
from harness.loop.closed_loop import (
    blocked_cv_rmse,
    closed_loop,
    diagnose,
    effective_points,
    fit_leaf,
    retrieval_summary,
    score_candidate,
)
from harness.loop.effects import simulate

BASE = ("multiple_scattering", "sphere_detection")

LEAVES = {
    "green": LeafBiochemistry(chlorophyll=45, carotenoids=9, anthocyanins=0.5, water=0.013,
                              dry_matter=0.005, scattering=2.8, scattering_exponent=0.3),
    "pale": LeafBiochemistry(chlorophyll=15, carotenoids=4, anthocyanins=0.2, water=0.010,
                             dry_matter=0.004, scattering=3.3, scattering_exponent=0.2),
    "dark": LeafBiochemistry(chlorophyll=70, carotenoids=14, anthocyanins=1.5, water=0.018,
                             dry_matter=0.008, scattering=2.4, scattering_exponent=0.4),
    "dry": LeafBiochemistry(chlorophyll=30, carotenoids=7, anthocyanins=0.3, brown=0.3, water=0.006,
                            dry_matter=0.009, scattering=3.0, scattering_exponent=0.1),
}


@dataclass(frozen=True)
class Case:
    """One synthetic leaf: ``truth`` effects (with ``params``) simulated, ``base`` declared to the fit."""

    name: str
    leaf: str
    truth: tuple[str, ...]
    params: dict = field(default_factory=dict)
    base: tuple[str, ...] = BASE
    seed: int = 0
    white_noise: float = 0.003     # per-point standard deviation, R and T
    correlated_noise: float = 0.002  # AR(1) component, correlation CORRELATION per nm
    correlation: float = 0.95
    library: tuple[str, ...] | None = None  # effects the loop may add (None: all of CANDIDATE_EFFECTS)

    @property
    def undeclared(self) -> tuple[str, ...]:
        return tuple(e for e in self.truth if e not in self.base)

    @property
    def outside_library(self) -> tuple[str, ...]:
        """Undeclared effects the loop's library lacks: no claim can explain them."""
        return () if self.library is None else tuple(e for e in self.undeclared if e not in self.library)


CASES = (
    # nulls: nothing undeclared
    Case("null-green", "green", BASE, seed=1),
    Case("null-pale", "pale", BASE, seed=2),
    Case("null-dark", "dark", BASE, seed=3),
    Case("null-dry", "dry", BASE, seed=4),
    # surface reflection
    Case("surface-40-green", "green", BASE + ("surface",), {"surface.alpha_deg": 40.0}, seed=5),
    Case("surface-60-pale", "pale", BASE + ("surface",), {"surface.alpha_deg": 60.0}, seed=6),
    Case("surface-25-dark", "dark", BASE + ("surface",), {"surface.alpha_deg": 25.0}, seed=7),
    Case("surface-50-dry", "dry", BASE + ("surface",), {"surface.alpha_deg": 50.0}, seed=8),
    # instrument bandpass and wavelength offset
    Case("bandpass-10-green", "green", BASE + ("bandpass",), {"bandpass.fwhm_nm": 10.0}, seed=9),
    Case("offset-2-pale", "pale", BASE + ("bandpass",), {"bandpass.fwhm_nm": 0.1, "bandpass.offset_nm": 2.0}, seed=10),
    Case("bandpass-15-offset-m3-dark", "dark", BASE + ("bandpass",),
         {"bandpass.fwhm_nm": 15.0, "bandpass.offset_nm": -3.0}, seed=11),
    Case("bandpass-8-offset-1-dry", "dry", BASE + ("bandpass",),
         {"bandpass.fwhm_nm": 8.0, "bandpass.offset_nm": 1.0}, seed=12),
    # two-layer asymmetry
    Case("two-layer-85-50-green", "green", BASE + ("two_layer",),
         {"two_layer.absorption_share": 0.85, "two_layer.scattering_share": 0.5}, seed=13),
    Case("two-layer-80-30-pale", "pale", BASE + ("two_layer",),
         {"two_layer.absorption_share": 0.8, "two_layer.scattering_share": 0.3}, seed=14),
    Case("two-layer-90-60-dark", "dark", BASE + ("two_layer",),
         {"two_layer.absorption_share": 0.9, "two_layer.scattering_share": 0.6}, seed=15),
    Case("two-layer-20-50-dry", "dry", BASE + ("two_layer",),
         {"two_layer.absorption_share": 0.2, "two_layer.scattering_share": 0.5}, seed=16),
    # detector: the fit assumes the unscattered beam is not seen
    Case("sphere-green", "green", BASE, base=("multiple_scattering",), seed=17),
    Case("sphere-pale", "pale", BASE, base=("multiple_scattering",), seed=18),
    # multiple scattering: the fit assumes single scattering
    Case("multiple-green", "green", BASE, base=("sphere_detection",), seed=19),
    Case("multiple-dark", "dark", BASE, base=("sphere_detection",), seed=20),
    # two undeclared effects at once
    Case("surface+bandpass-green", "green", BASE + ("surface", "bandpass"),
         {"surface.alpha_deg": 40.0, "bandpass.fwhm_nm": 12.0}, seed=21),
    Case("surface+two-layer-pale", "pale", BASE + ("surface", "two_layer"),
         {"surface.alpha_deg": 40.0, "two_layer.absorption_share": 0.85, "two_layer.scattering_share": 0.4}, seed=22),
    Case("bandpass+two-layer-dark", "dark", BASE + ("bandpass", "two_layer"),
         {"bandpass.fwhm_nm": 10.0, "bandpass.offset_nm": 1.5, "two_layer.absorption_share": 0.85,
          "two_layer.scattering_share": 0.5}, seed=23),
    Case("surface+offset-dry", "dry", BASE + ("surface", "bandpass"),
         {"surface.alpha_deg": 45.0, "bandpass.fwhm_nm": 0.1, "bandpass.offset_nm": -2.0}, seed=24),
)

#: Library gaps: an undeclared effect is left out of the loop's library, so the loop must end
#: with an 'unexplained residual' (and, ideally, claim nothing in its place).
GAP_CASES = (
    Case("gap-bandpass-10-green", "green", BASE + ("bandpass",), {"bandpass.fwhm_nm": 10.0}, seed=9,
         library=("surface", "two_layer")),
    Case("gap-bandpass-15-offset-m3-dark", "dark", BASE + ("bandpass",),
         {"bandpass.fwhm_nm": 15.0, "bandpass.offset_nm": -3.0}, seed=11, library=("surface", "two_layer")),
)


def noise(case: Case, n: int, step_nm: float) -> np.ndarray:
    """(2, n) noise for R and T: white plus AR(1) with correlation ``case.correlation`` per nm."""
    rng = np.random.default_rng(case.seed)
    rho = case.correlation**step_nm
    out = np.empty((2, n))
    for k in range(2):
        e = rng.normal(0.0, case.correlated_noise * np.sqrt(1 - rho**2), n)
        ar = np.empty(n)
        ar[0] = rng.normal(0.0, case.correlated_noise)
        for i in range(1, n):
            ar[i] = rho * ar[i - 1] + e[i]
        out[k] = ar + rng.normal(0.0, case.white_noise, n)
    return out


def synthesize(case: Case, step_nm: float = 1.0):
    """(wavelength, R, T, noise-free R, T) of ``case`` on 400-2450 nm."""
    wl = np.arange(400.0, 2451.0, step_nm)
    sim = simulate(LEAVES[case.leaf], wl, case.truth, case.params)
    e = noise(case, wl.size, step_nm)
    return wl, sim.reflectance + e[0], sim.transmittance + e[1], sim.reflectance, sim.transmittance


@dataclass(frozen=True)
class CaseOutcome:
    case: Case
    added: tuple[str, ...]
    detected: tuple[str, ...]
    missed: tuple[str, ...]
    false_claims: tuple[str, ...]
    unexplained: bool
    final_rmse: float
    noise_rmse: float
    seconds: float


def run_case(case: Case, step_nm: float = 1.0, cv_blocks: int = 5, unexplained_factor: float = 1.2,
             **loop_kwargs) -> CaseOutcome:
    """Run the loop on one case; 'unexplained': final residual RMSE > factor x the noise RMS."""
    wl, r, t, r0, t0 = synthesize(case, step_nm)
    if case.library is not None:
        loop_kwargs.setdefault("candidates", case.library)
    result = closed_loop(wl, r, t, base_effects=case.base, cv_blocks=cv_blocks, **loop_kwargs)
    added = result.added
    noise_rmse = float(np.sqrt(np.mean(np.concatenate([r - r0, t - t0]) ** 2)))
    final_rmse = float(np.sqrt(np.mean(result.final.residuals**2)))
    return CaseOutcome(
        case, added,
        detected=tuple(e for e in case.undeclared if e in added),
        missed=tuple(e for e in case.undeclared if e not in added),
        false_claims=tuple(e for e in added if e not in case.truth),
        unexplained=final_rmse > unexplained_factor * noise_rmse,
        final_rmse=final_rmse, noise_rmse=noise_rmse, seconds=result.seconds,
    )


def rates(outcomes) -> dict[str, float]:
    """Detection (undeclared effects found / undeclared), false-claim (cases with a claim not
    in the truth / cases; and on nulls only), unexplained (cases / cases)."""
    undeclared = sum(len(o.case.undeclared) for o in outcomes)
    nulls = [o for o in outcomes if not o.case.undeclared]
    return {
        "cases": len(outcomes),
        "detection": sum(len(o.detected) for o in outcomes) / undeclared if undeclared else float("nan"),
        "false_claim": sum(bool(o.false_claims) for o in outcomes) / len(outcomes),
        "false_claim_nulls": sum(bool(o.false_claims) for o in nulls) / len(nulls) if nulls else float("nan"),
        "unexplained": sum(o.unexplained for o in outcomes) / len(outcomes),
    }


# --------------------------------------------------------------------------- tests


def test_suite_definition():
    assert len(CASES) >= 20
    assert len({c.name for c in CASES}) == len(CASES)
    assert sum(not c.undeclared for c in CASES) >= 4
    undeclared = {e for c in CASES for e in c.undeclared}
    assert undeclared == {"surface", "bandpass", "two_layer", "sphere_detection", "multiple_scattering"}


def test_noise_is_realistic_and_reproducible():
    case = CASES[0]
    a, b = noise(case, 2051, 1.0), noise(case, 2051, 1.0)
    np.testing.assert_array_equal(a, b)
    assert 0.003 < a.std() < 0.0045
    x = a[0] - a[0].mean()
    assert 0.2 < np.sum(x[1:] * x[:-1]) / np.sum(x * x) < 0.5  # correlated, not white


def test_fit_diagnosis_and_scores_on_a_surface_case():
    case = next(c for c in CASES if c.name == "surface-40-green")
    wl, r, t, _, _ = synthesize(case, step_nm=5.0)
    base = fit_leaf(wl, r, t, case.base)
    diag = diagnose(base, ("surface", "two_layer"))
    assert set(diag.region_rmse) == {"VIS", "red_edge", "NIR", "SWIR"}
    assert diag.explained["surface"] > diag.explained["two_layer"]
    assert effective_points(base) < base.n_points
    score = score_candidate(base, "surface", wl, r, t, cv_blocks=3)
    assert score.delta_bic < -10 and score.cv_gain > 0.02
    assert score.fit.effect_params["surface.alpha_deg"] == pytest.approx(40.0, abs=8.0)


@pytest.mark.parametrize("name", ["null-green", "surface-40-green"])
def test_loop_fast_subset(name):
    case = next(c for c in CASES if c.name == name)
    outcome = run_case(case, step_nm=5.0, cv_blocks=3, candidates=("surface", "bandpass", "two_layer"))
    assert outcome.false_claims == ()
    assert outcome.missed == ()


def test_unexplained_residual_when_the_library_lacks_the_effect():
    """Simulated with a shifted 15 nm bandpass; the loop may add only surface and two_layer."""
    case = next(c for c in GAP_CASES if c.name == "gap-bandpass-15-offset-m3-dark")
    assert case.outside_library == ("bandpass",)
    outcome = run_case(case, step_nm=5.0, cv_blocks=3)
    assert outcome.unexplained  # structured residual left: 'unexplained residual'
    assert outcome.final_rmse > 1.5 * outcome.noise_rmse
    assert outcome.false_claims == ()  # and nothing from the library claimed in its place


def test_blocked_cv_of_a_perfect_model_is_small():
    leaf = LEAVES["green"]
    wl = np.arange(400.0, 2451.0, 10.0)
    sim = simulate(leaf, wl, BASE)
    assert blocked_cv_rmse(wl, sim.reflectance, sim.transmittance, BASE, blocks=3) < 2e-3


def test_retrieval_summary():
    s = retrieval_summary([1.0, 2.0, 3.0, np.nan], [1.0, 2.0, 4.0, 5.0])
    assert s["n"] == 3 and s["rmse"] == pytest.approx(np.sqrt(1 / 3))
    assert s["bias"] == pytest.approx(-1 / 3)


def test_retrieval_summary_of_no_pairs_is_nan_without_a_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "Mean of empty slice" would raise here
        s = retrieval_summary([np.nan, np.nan], [1.0, 2.0])
    assert s["n"] == 0 and all(np.isnan(s[k]) for k in ("rmse", "bias", "r2", "r2_corr"))


@pytest.mark.requires_angers
def test_loop_on_one_angers_leaf_adds_the_surface(angers_dir):
    from harness.io.spectra import read_angers

    (leaf,) = read_angers(angers_dir, ["an03r0002"])
    wl = leaf.wavelength_nm
    step = (wl - wl[0]) % 5 == 0
    result = closed_loop(wl[step], leaf.reflectance[step], leaf.transmittance[step], cv_blocks=0,
                         candidates=("surface", "two_layer"), max_steps=1)
    assert result.added == ("surface",)
    truth = angers_truth(leaf.metadata)
    assert abs(result.final.leaf.chlorophyll - truth["chlorophyll"]) < 8


def test_fit_with_the_plate_stack_recovers_a_prospect_d_leaf():
    # an independent engine's leaf (prosail), noise-free: the pile of plates is its structure, so
    # the fit reaches it, with the slab's structure fields not counted as parameters
    prosail = pytest.importorskip("prosail")
    wl = np.arange(400.0, 2451.0, 10.0)
    _, r, t = prosail.run_prospect(2.1, 38.0, 7.0, 0.0, 0.013, 0.0055, ant=0.8, prospect_version="D")
    index = (wl - 400).astype(int)
    fit = fit_leaf(wl, r[index], t[index], ("multiple_scattering", "sphere_detection", "plate_stack"),
                   free=FREE_G)
    assert fit.n_params == len(FREE_G) - 3 + 1
    assert fit.rmse_r < 1e-5 and fit.rmse_t < 1e-5
    assert fit.effect_params["plate_stack.plates"] == pytest.approx(2.1, rel=1e-3)
    assert fit.leaf.chlorophyll == pytest.approx(38.0, rel=1e-3)
    assert fit.leaf.water == pytest.approx(0.013, rel=1e-3)


def test_a_structure_the_base_cannot_carry_gets_no_branch():
    # the pile of plates needs the sphere: without it the loop must not try it (simulate would refuse)
    from harness.loop.noise import NoiseEstimate

    wl = np.arange(400.0, 2451.0, 25.0)
    sim = simulate(LeafBiochemistry(), wl, ("multiple_scattering", "sphere_detection"))
    tiny = NoiseEstimate(np.full(wl.size, 1e-6), np.full(wl.size, 1e-6), "test")
    result = closed_loop(wl, sim.reflectance, sim.transmittance, base_effects=("multiple_scattering",),
                         candidates=("plate_stack",), noise=tiny, cv_blocks=0)
    assert result.added == () and result.branches == ()
    assert result.branch_summary() == "-"


def test_branch_summary_names_what_each_branch_added_and_its_bic():
    from dataclasses import replace

    wl = np.arange(400.0, 2451.0, 50.0)
    sim = simulate(LeafBiochemistry(), wl, ("multiple_scattering", "sphere_detection"))
    result = closed_loop(wl, sim.reflectance, sim.transmittance, candidates=(), cv_blocks=0)
    base = result.base_effects
    two = replace(result, branches=((base, -10.04), (base + ("surface", "two_layer"), -12.36)))
    assert two.branch_summary() == "slab -10.0; surface+two_layer -12.4"


def _model_leaf_with_noise(step_nm: float = 25.0, sigma: float = 0.002):
    """The loop's own base model on a coarse grid with white noise of ``sigma``, and that noise."""
    from harness.loop.noise import NoiseEstimate

    wl = np.arange(400.0, 2451.0, step_nm)
    sim = simulate(LeafBiochemistry(), wl, ("multiple_scattering", "sphere_detection"))
    rng = np.random.default_rng(3)
    r = sim.reflectance + rng.normal(0.0, sigma, wl.size)
    t = sim.transmittance + rng.normal(0.0, sigma, wl.size)
    return wl, r, t, NoiseEstimate(np.full(wl.size, sigma), np.full(wl.size, sigma), "test")


def test_a_stop_ratio_of_zero_scores_candidates_on_a_fit_already_at_the_noise():
    wl, r, t, noise = _model_leaf_with_noise()
    stopped = closed_loop(wl, r, t, candidates=("bandpass",), noise=noise, cv_blocks=0)
    assert stopped.verdict.ratio < 1.5 and stopped.steps == ()  # explained: the default stops at once
    searched = closed_loop(wl, r, t, candidates=("bandpass",), noise=noise, cv_blocks=0, stop_ratio=0.0)
    assert len(searched.steps) == 1 and searched.steps[0].accepted is None  # scored, and nothing in noise
    assert searched.added == () and searched.final.effects == stopped.final.effects


def test_alternative_structures_are_tried_only_above_the_structure_ratio():
    wl, r, t, noise = _model_leaf_with_noise()
    kwargs = dict(candidates=("plate_stack",), noise=noise, cv_blocks=0, stop_ratio=0.0)
    assert closed_loop(wl, r, t, structure_ratio=1.1, **kwargs).branches == ()  # at the noise: not tried
    tried = closed_loop(wl, r, t, structure_ratio=0.0, **kwargs)
    assert tried.branches and tried.added == ()  # tried, and the slab's own outcome kept
