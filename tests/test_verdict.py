"""harness.loop.verdict: white noise reads as explained, structure as unexplained and located."""

import numpy as np

from harness.loop.noise import NoiseEstimate
from harness.loop.verdict import EXPLAINED, UNEXPLAINED, VERDICT_RATIO, judge

WL = np.arange(400.0, 2451.0, 5.0)
SIGMA = 0.002


def _noise():
    return NoiseEstimate(np.full(WL.size, SIGMA), np.full(WL.size, SIGMA), "floor")


def test_white_noise_is_explained():
    rng = np.random.default_rng(0)
    v = judge(WL, rng.normal(0, SIGMA, WL.size), rng.normal(0, SIGMA, WL.size), _noise())
    # 822 residuals of unit variance: the ratio is 1 within a few percent
    assert abs(v.ratio - 1.0) < 0.08
    assert v.label == EXPLAINED and v.explained and v.where == ""


def test_structure_is_unexplained_and_located():
    rng = np.random.default_rng(1)
    bump = 6 * SIGMA * np.exp(-0.5 * ((WL - 1900.0) / 80.0) ** 2)  # missing absorption: R and T both high
    rr = rng.normal(0, SIGMA, WL.size) + 0.5 * bump
    rt = rng.normal(0, SIGMA, WL.size) + bump
    v = judge(WL, rr, rt, _noise())
    assert v.label == UNEXPLAINED and v.ratio > VERDICT_RATIO
    assert v.where.startswith("SWIR") and "mostly T" in v.where and "R+T" in v.where


def test_points_left_out_are_not_judged():
    rr = np.full(WL.size, np.nan)
    rr[:10] = 0.0
    v = judge(WL, rr, np.where(np.isfinite(rr), 0.0, np.nan), _noise())
    assert v.ratio == 0.0 and v.explained


def test_verdict_does_not_depend_on_the_sampling_step():
    """A smooth misfit judged against the same noise reads the same at 1, 2, 5 and 10 nm."""
    ratios, labels = [], set()
    for step in (1.0, 2.0, 5.0, 10.0):
        wl = np.arange(400.0, 2451.0, step)
        misfit = 3 * SIGMA * np.sin(wl / 120.0)
        noise = NoiseEstimate(np.full(wl.size, SIGMA), np.full(wl.size, SIGMA), "floor")
        v = judge(wl, misfit, -misfit, noise)
        ratios.append(v.ratio)
        labels.add((v.label, v.where))
    # the RMS of a sampled sine converges to 3 / sqrt(2) = 2.12 as the grid refines
    assert max(ratios) - min(ratios) < 0.02 and len(labels) == 1
