"""Blender Cycles renders of the leaf slab (harness.render.cycles) against exact values.

Every render here is real Cycles (``bpy`` 5.0.x); the tests are skipped, with
the reason, where ``bpy`` cannot be imported.

Error budget (Blender 5.0.1, measured on a 2-core x86_64 VM):

* The whites are deterministic: a camera ray hits the plate, takes the sun's
  light there (a delta light, no random choice) and the bounce goes to the black
  world.  Every pixel reads float32(1/pi) = 0.31830987, so they are compared
  with 1/pi to float32 rounding (2**-24 relative) and their pixel spread must be 0.
* R and T are means of independent one-sample pixels; their standard error is
  std/sqrt(n).  That it is honest was measured: over 20 seeds the spread of the
  means over the mean reported SE was 0.66-1.18 for six (R, T) values, single
  and multiple scattering (test_standard_error_matches_spread_over_seeds).
* Bias: none measured at one sample per pixel.  Single scattering with 2**20
  paths per value agreed with the closed form within 1.2 SE on 8 values
  (relative SE 3e-5 to 6e-4), so any bias is below about 1e-4 relative.  (Several
  samples per pixel are biased in Cycles 5.0.1; see harness.render.cycles.)  Float32
  pixels add at most 2**-24 relative each (6e-8), summed in float64.
* So single scattering is asserted within 4 SE + 1e-6 x exact: 4 SE because
  eight comparisons at 3 SE would fail by chance with probability 2%, at 4 SE
  5e-4; the 1e-6 covers float32 rounding.  With 2**18 paths the SE is 5.6e-5
  to 1.2e-3 relative (measured |z| <= 1.8), so the test fails for a calibration
  error above 0.5% (asserted: 4 SE < 1% of the value) and for double
  scattering, which volume_bounces = 1 puts 100 or more SE above single.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from harness.render.cycles import (
    IDEAL_WHITE,
    MULTIPLE_SCATTERING,
    SINGLE_SCATTERING,
    WIDTH_RATIO,
    CyclesResult,
    render_cycles,
    render_cycles_faces,
)
from harness.physics.adding_doubling import stacked_slabs_fluxes
from harness.physics.dielectric_slab import dielectric_slab, unscattered_transmittance
from harness.model.params import LeafParams
from harness.physics.single_scattering import slab_single_scattering

#: Paths per value in the single-scattering comparison (a 512 x 512 image).
SAMPLES_SINGLE = 2**18
#: Paths per value elsewhere (256 x 256).
SAMPLES = 2**16
#: Standard errors allowed between Cycles and an exact value (module docstring).
Z_MAX = 4.0
#: Float32 rounding allowance, relative.
FLOAT_REL = 1e-6

#: albedo 0.5-0.9, tau 0.1-2, g 0 and 0.5, one at HyperBlend's thickness 0.002.
SINGLE_SETS = [
    # (albedo, tau, g, thickness)
    (0.5, 0.1, 0.0, 1.0),
    (0.9, 2.0, 0.5, 1.0),
    (0.7, 1.0, 0.0, 1.0),
    (0.8, 0.5, 0.5, 0.002),
]


def _slabs(sets) -> LeafParams:
    albedo, tau, g, d = (np.array(column, dtype=float) for column in zip(*sets))
    sigma_t = tau / d
    return LeafParams(sigma_t * (1 - albedo), sigma_t * albedo, g, d)


@pytest.fixture(scope="module")
def single():
    params = _slabs(SINGLE_SETS)
    return params, render_cycles(
        params, samples=SAMPLES_SINGLE, seed=7, volume_bounces=SINGLE_SCATTERING
    )


# ------------------------------------------------------------------ no render needed


def test_arguments_are_checked_before_rendering():
    params = LeafParams(1.0, 1.0)
    for bad in ({"samples": 0}, {"samples": 1}, {"samples": 2.5}, {"samples": True}, {"seed": -1},
                {"volume_bounces": -1}, {"width_ratio": 9.0}, {"width_ratio": float("nan")},
                {"threads": 0}):
        kwargs = {"samples": 16, "seed": 0, **bad}
        with pytest.raises(ValueError):
            render_cycles(params, **kwargs)
    with pytest.raises(TypeError):
        render_cycles([1.0, 1.0, 0.0], samples=16, seed=0)
    for index in (0.9, 3.5, True, "1.4", float("nan")):
        with pytest.raises(ValueError, match="index"):
            render_cycles_faces(params, index, samples=16, seed=0)
    with pytest.raises(ValueError):
        render_cycles_faces(params, 1.4, samples=1, seed=0)


def test_missing_bpy_is_a_clear_error(monkeypatch):
    import harness.render.cycles as cycles

    monkeypatch.setattr(cycles, "bpy_available", lambda: (False, "bpy cannot be imported: test"))
    with pytest.raises(cycles.CyclesError, match="bpy cannot be imported"):
        render_cycles(LeafParams(1.0, 1.0), samples=16, seed=0)


def test_result_checks_shapes():
    with pytest.raises(ValueError):
        CyclesResult(reflectance=[0.1], transmittance=[0.1], reflectance_se=[0.1, 0.2],
                     transmittance_se=[0.1])


# ------------------------------------------------------------------------ renders


@pytest.mark.requires_bpy
def test_whites_render_to_the_ideal_lambertian_radiance():
    result = render_cycles(LeafParams(1.0, 1.0), samples=1024, seed=0)
    ideal32 = float(np.float32(IDEAL_WHITE))
    for value, spread in ((result.white_reflector, result.white_reflector_std),
                          (result.white_transmitter, result.white_transmitter_std)):
        assert spread == 0.0  # every pixel the same number: deterministic
        assert value == pytest.approx(IDEAL_WHITE, rel=2.0**-24)
        assert value == ideal32
    assert result.blender_version.startswith("5.0")


@pytest.mark.requires_bpy
def test_no_scattering_renders_exact_zero():
    # Neither an empty box nor a purely absorbing one sends light to a camera:
    # the sun is invisible and the unscattered beam is not counted.
    result = render_cycles(LeafParams([0.0, 3.0], [0.0, 0.0]), samples=1024, seed=0)
    for values in (result.reflectance, result.transmittance,
                   result.reflectance_se, result.transmittance_se):
        assert values.tolist() == [0.0, 0.0]


@pytest.mark.requires_bpy
def test_samples_round_up_to_a_square_image_and_seed_repeats():
    params = LeafParams(0.3, 0.7, 0.2)
    first = render_cycles(params, samples=1000, seed=5)
    again = render_cycles(params, samples=1000, seed=5)
    other = render_cycles(params, samples=1000, seed=6)
    assert first.samples == 32 * 32
    assert first.reflectance.tolist() == again.reflectance.tolist()
    assert first.transmittance.tolist() == again.transmittance.tolist()
    assert first.reflectance.tolist() != other.reflectance.tolist()
    assert first.wall_s > 0 and first.seed == 5 and first.volume_bounces == MULTIPLE_SCATTERING


@pytest.mark.requires_bpy
@pytest.mark.slow
def test_single_scattering_matches_the_closed_form(single):
    params, rendered = single
    exact = slab_single_scattering(params)
    assert rendered.samples == SAMPLES_SINGLE
    for got, se, want in ((rendered.reflectance, rendered.reflectance_se, exact.reflectance),
                          (rendered.transmittance, rendered.transmittance_se, exact.transmittance)):
        # Power: the error bars are small enough to catch a 1% calibration error.
        assert np.all(Z_MAX * se < 1e-2 * want)
        assert np.all(np.abs(got - want) <= Z_MAX * se + FLOAT_REL * want), (got, want, se)


@pytest.mark.requires_bpy
@pytest.mark.slow
def test_a_second_bounce_is_detected(single):
    # volume_bounces = 1 adds double scattering: the comparison above must be
    # able to see it, and bounces must add light, never take it away.
    params, single_result = single
    double = render_cycles(params, samples=SAMPLES, seed=7, volume_bounces=1)
    multiple = render_cycles(params, samples=SAMPLES, seed=7)
    for name in ("reflectance", "transmittance"):
        s, d, m = (getattr(r, name) for r in (single_result, double, multiple))
        s_se, d_se, m_se = (getattr(r, name + "_se") for r in (single_result, double, multiple))
        excess = (d - s) / np.hypot(s_se, d_se)
        assert np.all(excess > 10 * Z_MAX), (name, excess)  # measured: 103-178
        assert np.all(m - d > -Z_MAX * np.hypot(d_se, m_se)), (name, m, d)


@pytest.mark.requires_bpy
@pytest.mark.slow
def test_standard_error_matches_spread_over_seeds():
    # 20 seeds: the sample standard deviation of the 20 means over the mean
    # reported SE is within the chi-square(19) 99.9% interval [0.56, 1.52].
    params = _slabs([(0.75, 2.0, 0.0, 1.0), (0.99, 2.0, 0.5, 1.0)])
    seeds = 20
    low, high = (math.sqrt(stats.chi2.ppf(q, seeds - 1) / (seeds - 1)) for q in (0.0005, 0.9995))
    for bounces in (SINGLE_SCATTERING, MULTIPLE_SCATTERING):
        runs = [render_cycles(params, samples=4096, seed=s, volume_bounces=bounces)
                for s in range(seeds)]
        for name in ("reflectance", "transmittance"):
            means = np.array([getattr(r, name) for r in runs])
            se = np.array([getattr(r, name + "_se") for r in runs]).mean(axis=0)
            ratio = means.std(axis=0, ddof=1) / se
            assert np.all((low < ratio) & (ratio < high)), (bounces, name, ratio)


@pytest.mark.requires_bpy
@pytest.mark.slow
def test_lateral_leakage_is_negligible():
    # Multiple scattering at albedo 0.99 and the largest g tested (0.5), at the
    # largest tau (2) and at the thinnest (0.1: the longest free paths run
    # furthest sideways).  One seed traces the same paths at every lateral ratio
    # until one reaches an edge, so a difference is leakage, not noise.
    # Measured (benchmarks/cycles_timing.py --leakage), in SE of ratio 1000:
    # ratio 10: -12.6 (R, tau 0.1), 30: -2.7, 100: -0.03, 300: 0.000.
    params = _slabs([(0.99, 2.0, 0.5, 1.0), (0.99, 0.1, 0.5, 1.0)])
    default, smaller, narrow = (
        render_cycles(params, samples=SAMPLES, seed=3, width_ratio=ratio)
        for ratio in (WIDTH_RATIO, 300.0, 10.0)
    )
    for name in ("reflectance", "transmittance"):
        se = getattr(default, name + "_se")
        shift = np.abs(getattr(smaller, name) - getattr(default, name))
        assert np.all(shift <= 0.01 * se), (name, shift / se)
    # The measurement can see leakage: at ratio 10 the thin slab loses light.
    thin_loss = (default.reflectance[1] - narrow.reflectance[1]) / default.reflectance_se[1]
    assert thin_loss > 5.0


# ------------------------------------------------------------------ dielectric faces
#
# render_cycles_faces: a smooth Glass BSDF on the box, the hemispherical R and T for a
# normal beam by reciprocity under a uniform sky.  Error budget (Blender 5.0.1, 2-core VM,
# 2026-12-21), against iadpython's Sample(n=...) (itself stable to 5e-5 from 16 to 48
# quadrature points on the hardest slab below):
# * statistical: the standard error std / sqrt(paths), as for the nadir renders;
# * systematic: at 1,048,576 paths, five slabs (tau 0.5-4, albedo 0.5-0.999, g 0-0.85,
#   n 1-1.55) were within 1.8 SE but one value: tau 4, albedo 0.999, g 0.85, n 1.45,
#   whose R was 2.7 SE (0.0012) low; two more seeds at 2,096,704 paths gave R -0.0005 and
#   +0.0006 (noise), T -0.0007 and -0.0006.  A bias of that size in T on the brightest,
#   most forward-scattering slab is therefore not ruled out: FACES_BIAS, 1e-3.

#: Paths per value in the faces comparisons (512 x 512).
SAMPLES_FACES = 2**18
#: Systematic allowance of Cycles' faces against the exact values, R and T (above).
FACES_BIAS = 1e-3


def _faces_allowance(se):
    return Z_MAX * se + FACES_BIAS


@pytest.mark.requires_bpy
def test_faces_sky_is_an_exact_reference_and_a_clear_slab_follows_fresnel():
    """No scattering: the faces alone, R and T against the beam's closed form and iadpython."""
    tau, n = np.array([0.5, 2.0]), 1.5
    result = render_cycles_faces(LeafParams(tau, 0.0), n, samples=2**16, seed=2)
    assert result.sky == 1.0 and result.detector == "hemispherical" and result.index == n
    assert math.isnan(result.white_reflector) and result.samples == 2**16
    exact_t = unscattered_transmittance(tau, n)
    exact_r = np.array([dielectric_slab(tau[i:i + 1], np.zeros(1), 0.0, n).reflectance[0] for i in range(2)])
    assert np.all(np.abs(result.transmittance - exact_t) <= Z_MAX * result.transmittance_se + 1e-6)
    assert np.all(np.abs(result.reflectance - exact_r) <= Z_MAX * result.reflectance_se + 1e-6)


@pytest.mark.requires_bpy
def test_faces_change_what_cycles_sees():
    """The fast subset: one scattering slab at n 1.45 against iadpython, and the same slab
    index-matched, which must differ by several times the allowance (measured 0.025 in R, 3.9 x)."""
    params = LeafParams(0.1, 0.9, 0.5)
    faces = render_cycles_faces(params, 1.45, samples=2**16, seed=4)
    matched = render_cycles_faces(params, 1.0, samples=2**16, seed=4)
    exact = dielectric_slab(np.array([1.0]), np.array([0.9]), 0.5, 1.45)
    assert abs(faces.reflectance[0] - exact.reflectance[0]) <= _faces_allowance(faces.reflectance_se[0])
    assert abs(faces.transmittance[0] - exact.transmittance[0]) <= _faces_allowance(faces.transmittance_se[0])
    assert faces.reflectance[0] - matched.reflectance[0] > 3 * _faces_allowance(faces.reflectance_se[0])


@pytest.mark.requires_bpy
@pytest.mark.slow
@pytest.mark.parametrize("tau, albedo, g, n", [(0.5, 0.5, 0.0, 1.33), (1.0, 0.99, 0.0, 1.55),
                                               (2.0, 0.99, 0.8, 1.55), (4.0, 0.999, 0.5, 1.45),
                                               (1.0, 0.9, 0.5, 1.0)])
def test_faces_match_adding_doubling_with_fresnel_boundaries(tau, albedo, g, n):
    params = LeafParams(tau * (1 - albedo), tau * albedo, g)
    rendered = render_cycles_faces(params, n, samples=SAMPLES_FACES, seed=11)
    exact = dielectric_slab(np.array([tau]), np.array([albedo]), g, n)
    for got, se, want in ((rendered.reflectance, rendered.reflectance_se, exact.reflectance),
                          (rendered.transmittance, rendered.transmittance_se, exact.transmittance)):
        assert np.all(np.abs(got - want) <= _faces_allowance(se)), (got, want, se)
        assert np.all(_faces_allowance(se) < 0.005)  # the exact-solution budget of the scene components


@pytest.mark.requires_bpy
def test_two_layers_are_seen_the_right_way_up():
    """Two unequal layers at n 1 (absorption mostly below) against the exact adding of their
    matrices.  The leaf turned over transmits 0.030 more (0.3652 against 0.3352), several times
    the allowance: a camera under the leaf with the sky above would measure that one."""
    g = 0.5
    top, low = LeafParams(0.2 * 0.3, 0.7 * 3.0, g), LeafParams(0.8 * 0.3, 0.3 * 3.0, g)
    got = render_cycles_faces(top, 1.0, lower_layer=low, samples=2**16, seed=5)

    def stack(*layers):
        return stacked_slabs_fluxes(g, [[p.optical_thickness[0] for p in layers]], [[p.albedo[0] for p in layers]])[0]

    upright, turned = stack(top, low), stack(low, top)
    for value, se, want in ((got.reflectance[0], got.reflectance_se[0], upright[0]),
                            (got.transmittance[0], got.transmittance_se[0], upright[1])):
        assert abs(value - want) <= _faces_allowance(se), (value, want, se)
    assert abs(turned[1] - upright[1]) > 3 * _faces_allowance(got.transmittance_se[0])


@pytest.mark.requires_bpy
def test_two_equal_layers_with_faces_are_the_slab():
    """Two equal halves at n 1.45 (the open inner faces through a Transparent BSDF, glass
    outside) against iadpython's one slab; the same halves without faces differ by 0.04 in
    T (measured 0.0004 and 0.0014 from the slab at 2**16 paths)."""
    half = LeafParams(0.05, 0.95, 0.5)
    got = render_cycles_faces(half, 1.45, lower_layer=half, samples=2**16, seed=6)
    exact = dielectric_slab(np.array([2.0]), np.array([0.95]), 0.5, 1.45)
    assert abs(got.reflectance[0] - exact.reflectance[0]) <= _faces_allowance(got.reflectance_se[0])
    assert abs(got.transmittance[0] - exact.transmittance[0]) <= _faces_allowance(got.transmittance_se[0])
    matched = dielectric_slab(np.array([2.0]), np.array([0.95]), 0.5, 1.0)
    assert abs(matched.transmittance[0] - exact.transmittance[0]) > 3 * _faces_allowance(got.transmittance_se[0])


def test_a_lower_layer_must_match_the_slabs():
    params = LeafParams([1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="lower_layer"):
        render_cycles_faces(params, 1.4, lower_layer=LeafParams(1.0, 1.0), samples=16, seed=0)
