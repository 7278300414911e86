"""harness.loop.generalisation: what counts as right, the rates, the sampling variants, and the
step-invariant count of independent points."""

from types import SimpleNamespace

import numpy as np
import pytest

from harness.loop.closed_loop import CORRELATION_LENGTH_NM, effective_points
from harness.loop.generalisation import (STABILITY_FWHM_NM, STABILITY_STEPS_NM, CaseOutcome, expected_effects, rates,
                                         stability_variants)
from harness.loop.runner import LeafInput
from harness.model.biochemistry import LeafBiochemistry


def _fit(step_nm: float, n_params: int = 9):
    wl = np.arange(400.0, 2450.0 + 1e-9, step_nm)
    rng = np.random.default_rng(int(step_nm))
    res = rng.normal(0, 1e-3, wl.size)
    return SimpleNamespace(wavelength_nm=wl, residual_r=res, residual_t=res, n_points=2 * wl.size, n_params=n_params)


def test_correlation_length_count_does_not_depend_on_the_step():
    counts = {step: effective_points(_fit(step), CORRELATION_LENGTH_NM) for step in STABILITY_STEPS_NM}
    # 2050 nm of spectrum in 10 nm bins: 206 bins (the last holds 2450 nm alone), R and T
    assert set(counts.values()) == {2 * 206.0}
    # the lag-1 count changes with the step: white residuals here give about n itself
    assert effective_points(_fit(1.0)) > 5 * effective_points(_fit(10.0))


def test_expected_effects():
    case = lambda engine, effects, n=1.45: SimpleNamespace(engine=engine, effects=effects, truth={"n": n})  # noqa: E731
    assert expected_effects(case("prospect-d", ())) == ("surface",)
    assert expected_effects(case("iadpython", (), n=1.0)) == ()
    assert expected_effects(case("iadpython", ("offset",))) == ("surface", "bandpass")
    assert expected_effects(case("prospect-5", ("gain", "bandpass"))) == ("surface", "bandpass")
    assert expected_effects(case("prospect-d", ("stray_light",))) == ("surface",)


def _outcome(effects, in_library, expected, added, verdict, ratio):
    false = tuple(e for e in added if e not in expected)
    missed = tuple(e for e in expected if e not in added)
    return CaseOutcome("c", "prospect-d", effects, in_library, expected, added, false, missed, verdict, ratio, "",
                       float("nan"), 0.5, {}, {}, {}, 1.0)


def test_rates_count_what_they_say():
    outs = [
        _outcome((), True, ("surface",), ("surface",), "explained within noise", 1.1),
        _outcome((), True, ("surface",), ("surface", "two_layer"), "unexplained residual", 3.0),
        _outcome(("bandpass",), True, ("surface", "bandpass"), ("surface", "bandpass"), "explained within noise", 1.2),
        _outcome(("gain",), False, ("surface",), ("surface",), "unexplained residual", 2.5),
    ]
    r = rates(outs)
    assert r["cases"] == 4 and r["nulls"] == 2
    assert r["false_claim_nulls"] == 0.5 and r["false_claim_all"] == 0.25 and r["false_instrument_nulls"] == 0.0
    assert r["instrument_detection"] == 1.0 and r["surface_detection"] == 1.0
    assert r["explained_in_library"] == pytest.approx(2 / 3)
    assert r["unexplained_out_of_library"] == 1.0
    assert r["median_ratio_in_library"] == 1.2


def test_detection_is_read_per_band_of_the_instrument_signal():
    from dataclasses import replace

    from harness.loop.generalisation import signal_band
    from harness.report.generalisation import case_rows, rate_rows

    assert [signal_band(x) for x in (0.0, 44.0, 99.9, 100.0, 999.0, 1000.0, 1e6)] == \
        ["0-100", "0-100", "0-100", "100-1000", "100-1000", ">= 1000", ">= 1000"]
    found = _outcome(("bandpass",), True, ("surface", "bandpass"), ("surface", "bandpass"), "explained within noise", 1.0)
    missed = _outcome(("bandpass",), True, ("surface", "bandpass"), ("surface",), "explained within noise", 1.0)
    outs = [replace(found, instrument_signal=2500.0), replace(missed, instrument_signal=40.0),
            replace(found, instrument_signal=150.0), replace(missed, instrument_signal=300.0),
            _outcome((), True, ("surface",), ("surface",), "explained within noise", 1.0)]
    header, rows = rate_rows({"free-g": outs})
    by_group = {row[1]: dict(zip(header, row)) for row in rows}
    assert by_group["instrument signal chi2 0-100"]["instrument_detection"] == 0.0
    assert by_group["instrument signal chi2 100-1000"]["instrument_detection"] == 0.5
    assert by_group["instrument signal chi2 >= 1000"]["instrument_detection"] == 1.0
    assert by_group["instrument signal chi2 100-1000"]["cases"] == 2  # the null is in no band
    header, rows = case_rows({"free-g": outs})
    assert [row[header.index("instrument_signal")] for row in rows] == [2500.0, 40.0, 150.0, 300.0, 0.0]


def test_stability_variants_resample_and_smooth():
    wl = np.arange(400.0, 2451.0)
    r = 0.3 + 0.1 * np.sin(wl / 50.0)
    leaf = LeafInput("x", wl, r, 0.9 - r)
    variants = dict(stability_variants(leaf))
    assert len(variants) == len(STABILITY_STEPS_NM) + len(STABILITY_FWHM_NM)
    ten = variants["step 10 nm"]
    np.testing.assert_array_equal(ten.wavelength_nm, np.arange(400.0, 2451.0, 10.0))
    np.testing.assert_array_equal(ten.reflectance, r[::10])
    smooth = variants["bandpass 10 nm"]
    assert smooth.wavelength_nm.size == 411
    # a Gaussian of 10 nm FWHM damps a sine of period 2 pi 50 nm by exp(-(sigma k)^2 / 2) = 0.997
    inner = (smooth.wavelength_nm > 450) & (smooth.wavelength_nm < 2400)
    np.testing.assert_allclose(smooth.reflectance[inner] - 0.3, 0.1 * np.sin(smooth.wavelength_nm[inner] / 50.0)
                               * np.exp(-0.5 * (10.0 / 2.3548 / 50.0) ** 2), atol=2e-5)
    with pytest.raises(ValueError, match="1 nm"):
        stability_variants(LeafInput("y", wl[::2], r[::2], r[::2]))


def _scored(engine, added, n=1.45):
    from harness.loop.generalisation import score_case

    case = SimpleNamespace(name="c", engine=engine, effects=(), in_library=True, truth={"n": n, "g": 0.6},
                           instrument_signal=0.0)
    leaf = LeafBiochemistry()
    verdict = SimpleNamespace(label="explained within noise", ratio=1.0, where="-")
    result = SimpleNamespace(loop=SimpleNamespace(added=added, final=SimpleNamespace(leaf=leaf, effect_params={}), verdict=verdict,
                                                  branch_summary=lambda: "-"),
                             anchor=None, leaf=SimpleNamespace(truth={}), seconds=1.0)
    return score_case(case, result)


def test_a_pile_of_plates_is_the_surface_answer_and_only_prospects_structure():
    from harness.loop.generalisation import claims

    assert claims(("plate_stack", "bandpass")) == ("surface", "plate_stack", "bandpass")
    assert claims(("dielectric_faces", "surface")) == ("surface",)
    on_prospect = _scored("prospect-d", ("plate_stack",))
    assert on_prospect.false_claims == () and on_prospect.missed == ()
    on_slab = _scored("iadpython", ("plate_stack",))
    assert on_slab.false_claims == ("plate_stack",) and on_slab.missed == ()
    assert _scored("prospect-5", ("surface", "two_layer")).false_claims == ("two_layer",)
    assert _scored("iadpython", ("bandpass",), n=1.0).false_claims == ("bandpass",)


@pytest.mark.slow
def test_prospect_d_null_gets_its_own_structure_and_nothing_else():
    # the fast subset of the independent-engine suite for PROSPECT: the first PROSPECT-D null of the
    # committed suite (seed 0), through the free-g loop as `generalise` runs it
    from harness.loop.generalisation import case_input, score_case
    from harness.loop.runner import LoopConfig, analyse_leaf
    from harness.validate.synthetic_leaves import suite

    case = next(c for c in suite(seed=0, n_null=3, n_in_library=0, n_out_of_library=0) if c.engine == "prospect-d")
    config = LoopConfig(model="free-g", engine="adding-doubling", anchor=False, calibrated_retrieval=False)
    result = analyse_leaf(case_input(case), config)
    outcome = score_case(case, result)
    assert outcome.added == ("surface", "plate_stack")
    assert outcome.false_claims == () and outcome.verdict == "explained within noise", outcome
    # the slab's own selection was made first and lost on BIC: both branches are on record
    (slab, slab_bic), (plates, plates_bic) = result.loop.branches
    assert "plate_stack" not in slab and plates[-1] == "plate_stack" and plates_bic < slab_bic
    assert outcome.branches == result.loop.branch_summary() and "plate_stack" in outcome.branches


@pytest.mark.slow
def test_prospect_5_null_is_explained_by_its_own_calibration_without_a_second_layer():
    # PROSPECT-5's n(lambda) and pigment K are another calibration than PROSPECT-D's: with
    # PROSPECT-D's alone, all 13 PROSPECT-5 nulls of the committed suite got a false two_layer at
    # 3.3-3.9 x the noise.  The free-g base fits the blend of the two calibrations.
    from harness.loop.generalisation import case_input, score_case
    from harness.loop.runner import LoopConfig, analyse_leaf
    from harness.validate.synthetic_leaves import suite

    case = next(c for c in suite(seed=0, n_null=3, n_in_library=0, n_out_of_library=0) if c.engine == "prospect-5")
    config = LoopConfig(model="free-g", engine="adding-doubling", anchor=False, calibrated_retrieval=False)
    outcome = score_case(case, analyse_leaf(case_input(case), config))
    assert outcome.false_claims == () and outcome.verdict == "explained within noise", outcome
    assert "plate_stack" in outcome.added
    assert outcome.prospect5_weight > 0.9, outcome  # measured: 1.000


@pytest.mark.slow
def test_bandpass_on_an_iadpython_leaf_is_found_below_the_verdict_ratio():
    # a 14.6 nm FWHM slit on an adding-doubling leaf with n = 1.45 faces: with the faces alone the
    # fit is at 1.4 x the noise, already "explained"; the free-g loop searches on
    from harness.loop.generalisation import case_input, score_case
    from harness.loop.runner import LoopConfig, analyse_leaf
    from harness.validate.synthetic_leaves import suite

    case = suite(seed=0, n_null=1, n_in_library=1, n_out_of_library=0, engines=("iadpython",))[1]
    assert case.effects == ("bandpass",)
    config = LoopConfig(model="free-g", engine="adding-doubling", anchor=False, calibrated_retrieval=False)
    result = analyse_leaf(case_input(case), config)
    outcome = score_case(case, result)
    assert outcome.added == ("surface", "bandpass") and outcome.false_claims == ()
    assert outcome.verdict == "explained within noise" and outcome.ratio < 1.1
    assert abs(result.loop.final.effect_params["bandpass.fwhm_nm"] - case.instrument.fwhm_nm) < 2.0


@pytest.mark.slow
def test_a_bandpass_that_leaves_little_more_than_the_noise_is_still_found():
    # the committed suite's iadpython-036-bandpass: an 8.1 nm slit whose change is chi^2 142 over
    # 822 points; the faces alone fit it within 1.03 x the noise, which stopped the search (the
    # free-g loop's old stop at 1.1 x the noise) before the bandpass was scored
    from harness.loop.generalisation import case_input, score_case
    from harness.loop.runner import LoopConfig, analyse_leaf
    from harness.validate.synthetic_leaves import suite

    case = next(c for c in suite(seed=0) if c.name == "iadpython-036-bandpass")
    assert 100 < case.instrument_signal < 200
    config = LoopConfig(model="free-g", engine="adding-doubling", anchor=False, calibrated_retrieval=False)
    result = analyse_leaf(case_input(case), config)
    outcome = score_case(case, result)
    assert "bandpass" in outcome.added and outcome.false_claims == (), outcome
    assert outcome.verdict == "explained within noise"
    assert abs(result.loop.final.effect_params["bandpass.fwhm_nm"] - case.instrument.fwhm_nm) < 1.0  # measured: 0.05


@pytest.mark.slow
def test_sampling_step_and_smoothing_do_not_change_the_effects_or_the_verdict():
    # one iadpython leaf (n = 1.45 faces, noise 0.001) as `generalise` makes it at 1 nm, then at
    # 2, 5 and 10 nm and after 2, 6 and 10 nm bandpasses: the free-g loop on each variant's own grid
    from harness.loop.generalisation import synthetic_stability_leaves
    from harness.loop.runner import LoopConfig, run_leaves

    (leaf,) = synthetic_stability_leaves(1, seed=0)
    variants = stability_variants(leaf)
    config = LoopConfig(step_nm=1.0, engine="adding-doubling", model="free-g", anchor=False,
                        calibrated_retrieval=False)
    results = run_leaves([v for _, v in variants], config)
    outcomes = {label: (r.loop.added, r.loop.verdict.label) for (label, _), r in zip(variants, results)}
    physical = {label: (tuple(e for e in added if e != "bandpass"), verdict)
                for label, (added, verdict) in outcomes.items()}
    assert set(physical.values()) == {(("dielectric_faces",), "explained within noise")}, outcomes
    # a bandpass only where one was applied, and then of about its width (the search goes on below
    # the noise, so a 6 or 10 nm smoothing may rightly be found)
    fitted = {label: r.loop.final.effect_params["bandpass.fwhm_nm"] for (label, _), r in zip(variants, results)
              if "bandpass" in r.loop.added}
    assert all(label.startswith("bandpass") for label in fitted), outcomes
    # measured: 5.89 and 9.89 nm for the 6 and 10 nm bandpasses; the 2 nm one is not found
    assert all(abs(fwhm - float(label.split()[1])) < 0.5 for label, fwhm in fitted.items()), fitted
