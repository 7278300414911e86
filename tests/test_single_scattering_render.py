"""POV-Ray's rendered R and T against the closed-form single-scattering oracle.

Every render here is the real POV-Ray 3.7 binary through ``harness.render.forward``.

Error budget (measured with the default MediaQuality on POV-Ray 3.7.0.10, see
test_half_float_error_is_rounding_plus_measured_discretisation for the method):

* Output: POV-Ray writes half-float EXR.  A value of at least 2**-14 (6.1e-5)
  rounds to nearest with a relative error of at most 2**-11 (4.9e-4); smaller
  (subnormal) values with an absolute error of at most 2**-25 (3.0e-8).  The
  white references render exactly 1.0 (tests/test_calibration.py), so dividing
  by them adds nothing.
* Discretisation of the media integral (method 2, 100 intervals, 3 samples):
  relative, a function of optical thickness only.  Measured on R: |d| <= 1.3e-5
  for tau <= 2, 4.7e-5 at tau = 5, 1.9e-4 at tau = 10 (d < 0: POV-Ray low);
  on T: |d| <= 1.3e-5 for every tau up to 10.  (It grows beyond: -1e-3 at
  tau = 20, -4.6e-3 at tau = 50, not covered here.)
* So over tau in [0.05, 10] the total relative error is at most
  4.9e-4 + 1.9e-4 = 6.8e-4 (measured worst: 6.4e-4 on a 1560-point grid), and
  the absolute error of subnormal values at most 3e-8 + 1.9e-4 * value.  Both
  are below the project's done-when tolerance max(5e-4 absolute, 0.5% relative)
  with a margin of about 7x; that tolerance is the project's and is used as is.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.render.cache import RenderCache
from harness.render.forward import forward
from harness.model.params import MAX_ABS_ASYMMETRY, MAX_OPTICAL_THICKNESS, LeafParams, ParameterError
from harness.scene.batch import MediaQuality, batch_include, pack_tiles
from harness.physics.single_scattering import slab_single_scattering

#: The project's done-when tolerance.
ABS_TOL = 5e-4
REL_TOL = 5e-3
#: Half-float relative rounding bound (round to nearest, 11 significant bits).
HALF_REL = 2.0**-11
#: Smallest normal half float.
HALF_MIN_NORMAL = 2.0**-14


def _tile_fills(params: LeafParams) -> set[int]:
    """How many parameter sets sit on each tile of the packing."""
    return set((pack_tiles(params).index >= 0).sum(axis=1).tolist())


# --------------------------------------------------------------------------
# 1. Done-when: >= 200 points, tau 0.05-10, g -0.9..0.9, within tolerance.
# --------------------------------------------------------------------------


def _done_when_grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tau, albedo, g) of the done-when grid: 280 + 7 points."""
    tau = np.geomspace(0.05, 10.0, 8)
    albedo = np.array([0.0, 1e-3, 0.05, 0.3, 0.7, 0.999, 1.0])
    g = np.array([-0.9, -0.45, 0.0, 0.45, 0.9])
    t, a, gg = (x.ravel() for x in np.meshgrid(tau, albedo, g, indexing="ij"))
    # 8 * 7 = 56 sets per g: 18 full tiles and one tile holding 2 sets, per g.
    # Extra g values with 1 set and with 4 sets (a full tile and a single), at
    # the ends of the tau range, so tiles of 1, 2 and 3 sets all occur.
    extra = [
        (0.05, 0.5, 0.2),
        (10.0, 0.999, -0.7),
        (0.05, 1.0, 0.7),
        (1.0, 0.5, 0.7),
        (10.0, 0.01, 0.7),
        (3.0, 0.9, 0.7),
        (0.3, 0.6, -0.2),
    ]
    t = np.concatenate([t, [e[0] for e in extra]])
    a = np.concatenate([a, [e[1] for e in extra]])
    gg = np.concatenate([gg, [e[2] for e in extra]])
    return t, a, gg


@pytest.mark.requires_povray
def test_render_matches_single_scattering_closed_form(tmp_path):
    tau, albedo, g = _done_when_grid()
    # Unit thickness except for a third of the points, to exercise d != 1
    # (R and T depend on sigma * d only).
    thickness = np.where(np.arange(tau.size) % 3 == 0, 0.25, 1.0)
    params = LeafParams(tau * (1 - albedo) / thickness, tau * albedo / thickness, g, thickness)
    assert len(params) >= 200
    assert params.optical_thickness.min() == pytest.approx(0.05)
    assert params.optical_thickness.max() == pytest.approx(10.0)
    assert g.min() == -0.9 and g.max() == 0.9
    assert _tile_fills(params) == {1, 2, 3}

    result = forward(params, cache=RenderCache(tmp_path), workers=1)  # one batch
    assert len(result.renders) == 1
    exact = slab_single_scattering(params)

    worst = None
    for name in ("reflectance", "transmittance"):
        rendered = getattr(result, name)
        truth = getattr(exact, name)
        error = np.abs(rendered - truth)
        allowed = np.maximum(ABS_TOL, REL_TOL * np.abs(truth))
        ratio = error / allowed
        i = int(np.argmax(ratio))
        if worst is None or ratio[i] > worst[0]:
            worst = (ratio[i], name, i, rendered[i], truth[i], error[i])
        big = truth >= HALF_MIN_NORMAL
        relative = np.divide(error, np.abs(truth), out=np.zeros_like(error), where=big)
        j = int(np.argmax(relative))
        print(
            f"\n{name}: worst relative error {relative[j]:.3e} (values >= 2**-14) at "
            f"tau={tau[j]:.4g} albedo={albedo[j]:.4g} g={g[j]:+.3g} "
            f"(rendered {rendered[j]:.8g}, exact {truth[j]:.8g})"
        )
        assert np.all(error <= allowed), (
            f"{name}: {int((error > allowed).sum())} points outside tolerance, "
            f"worst at index {i}: rendered {rendered[i]!r}, exact {truth[i]!r}"
        )

    ratio, name, i, rendered, truth, error = worst
    print(
        f"worst case of {len(params)} points vs max({ABS_TOL} abs, {REL_TOL:.1%} rel): {name} "
        f"sigma_a={params.sigma_a[i]:.6g} sigma_s={params.sigma_s[i]:.6g} g={params.g[i]:+.3g} "
        f"thickness={params.thickness[i]:g} (tau={tau[i]:.4g}, albedo={albedo[i]:.4g}): "
        f"rendered {rendered:.8g}, exact {truth:.8g}, error {error:.3e} "
        f"(relative {error / truth if truth else float('nan'):.3e}), {ratio:.1%} of tolerance"
    )


# --------------------------------------------------------------------------
# 2. No scattering: R = T = 0 exactly.
# --------------------------------------------------------------------------


@pytest.mark.requires_povray
def test_absorbing_and_empty_leaves_render_exactly_zero(tmp_path):
    sigma_a = np.array([0.05, 1.0, 10.0, MAX_OPTICAL_THICKNESS, 0.0, 0.0, 0.0, 2.0])
    g = np.array([0.0, -0.9, 0.9, 0.5, 0.0, -0.9, 0.9, 0.99])
    params = LeafParams(sigma_a, 0.0, g)
    result = forward(params, cache=RenderCache(tmp_path))
    exact = slab_single_scattering(params)
    # Exactly zero: no scattering medium, nothing in the scene behind the slab
    # for the detector to see (background 0), and the sun is never seen.
    assert np.array_equal(result.reflectance, np.zeros(len(params)))
    assert np.array_equal(result.transmittance, np.zeros(len(params)))
    assert np.array_equal(exact.reflectance, np.zeros(len(params)))
    assert np.array_equal(exact.transmittance, np.zeros(len(params)))


# --------------------------------------------------------------------------
# 5. Tile independence and determinism.
# --------------------------------------------------------------------------

TARGET = (0.3137, 0.8521, 0.35)  # sigma_a, sigma_s, g of the set that is followed
OPAQUE = (MAX_OPTICAL_THICKNESS, 0.0)  # absorbs everything
THICK = (0.0, 10.0)  # conservative scattering, tau 10
FORWARD_G = 0.99  # strongly forward-scattering
BACKWARD_G = -0.99


def _layout(before_same_g: int, lower_g_tiles: int, higher_g_sets: int):
    """A batch around TARGET: returns (params, index of TARGET in it).

    ``before_same_g`` sets with TARGET's g come before it in the input (so it
    lands on channel ``before_same_g % 3``), ``lower_g_tiles`` sets of smaller
    g (one tile each: all different g) move its tile along the grid, and
    ``higher_g_sets`` forward-scattering sets come after.
    """
    rows = []
    for k in range(lower_g_tiles):
        a, s = (OPAQUE, THICK)[k % 2]
        rows.append((a, s, BACKWARD_G + 0.01 * k))
    for k in range(before_same_g):
        a, s = (OPAQUE, THICK)[k % 2]
        rows.append((a, s, TARGET[2]))
    target_index = len(rows)
    rows.append(TARGET)
    rows.append((THICK[0], THICK[1], TARGET[2]))  # a thick neighbour on its tile
    rows.append((OPAQUE[0], OPAQUE[1], TARGET[2]))
    for k in range(higher_g_sets):
        rows.append((0.1 * k, 5.0, FORWARD_G))
    a, s, g = (np.array(c, dtype=float) for c in zip(*rows))
    return LeafParams(a, s, g), target_index


def _position(params: LeafParams, index: int) -> tuple[int, int]:
    tiles = pack_tiles(params)
    tile, channel = np.argwhere(tiles.index == index)[0]
    return int(tile), int(channel)


@pytest.mark.requires_povray
def test_a_set_renders_bit_identically_alone_and_anywhere_in_a_batch(tmp_path):
    alone = forward(LeafParams(*TARGET), cache=RenderCache(tmp_path / "alone"), workers=1)
    assert alone.reflectance[0] > 0 and alone.transmittance[0] > 0

    layouts = [(0, 0, 0), (1, 5, 7), (2, 40, 3)]
    positions = set()
    for k, layout in enumerate(layouts):
        params, i = _layout(*layout)
        positions.add(_position(params, i))
        batch = forward(params, cache=RenderCache(tmp_path / f"{k}"), workers=2)
        assert all(not r.cached for r in batch.renders)
        assert batch.reflectance[i] == alone.reflectance[0], layout
        assert batch.transmittance[i] == alone.transmittance[0], layout
    # The followed set really moved: three channels, three different tiles.
    assert {c for _, c in positions} == {0, 1, 2}
    assert len({t for t, _ in positions}) == 3


@pytest.mark.requires_povray
def test_rendering_twice_is_bit_identical(tmp_path):
    params, _ = _layout(1, 5, 7)
    first = forward(params, cache=RenderCache(tmp_path / "a"), workers=1)
    second = forward(params, cache=RenderCache(tmp_path / "b"), workers=1)
    assert not first.renders[0].cached and not second.renders[0].cached
    assert first.renders[0].cache_key == second.renders[0].cache_key
    assert np.array_equal(first.reflectance, second.reflectance)
    assert np.array_equal(first.transmittance, second.transmittance)


# --------------------------------------------------------------------------
# 6. Half-float output: rounding to nearest half plus a measured discretisation.
# --------------------------------------------------------------------------

#: Converged regime: optical thicknesses where the measured discretisation
#: error is about 1e-5 relative or less (see module docstring).
CONVERGED_TAU = (0.05, 0.2, 0.5, 1.0, 2.0)
#: Upper bound asserted for the discretisation error there: the largest bound
#: measured (1.3e-5, T at tau = 0.05 with this test's seed) with a 2x margin.
CONVERGED_DISCRETISATION = 2.6e-5
#: POV-Ray's colours are single-precision floats: the discretisation factor of
#: two sets with the same tau may differ by a few float ulps (6e-8 each).
FLOAT32_SLACK = 1e-6


@pytest.mark.requires_povray
def test_half_float_error_is_rounding_plus_measured_discretisation(tmp_path):
    """Measure the discretisation error d(tau) free of half-float rounding.

    For a homogeneous slab the media discretisation error is a relative factor
    (1 + d) that depends on the optical thickness only, not on albedo or g
    (both only scale the integrand).  A rendered half h is the nearest half to
    x = exact * (1 + d), so x lies in [h - down/2, h + up/2] (down, up: the gaps
    to the neighbouring halves), which bounds d to an interval.  Intersecting
    the intervals of the (at least 75 of 150) sets of the same tau pins d down to about 1e-5 and
    tests the model (an empty intersection would mean some error is neither
    rounding to nearest half nor a common discretisation factor).

    Measured (POV-Ray 3.7.0.10, default MediaQuality, this seed), d in units
    of 1e-6: R: tau 0.05 [-0.6, 5.6], 0.2 [-5.1, 5.5], 0.5 [-0.9, 1.4],
    1 [-10.9, 4.2], 2 [-10.9, -2.7]; T: tau 0.05 [-12.7, 1.5], 0.2 [-0.5, 1.9],
    0.5 [-4.4, 3.7], 1 [-2.1, 5.4], 2 [-1.5, 8.2].  So |d| <= 1.3e-5 and the
    largest relative error |rendered / exact - 1| measured is 4.76e-4, inside
    the half-float bound 2**-11 = 4.88e-4 alone; asserted: <= 2**-11 + |d|.
    """
    rng = np.random.default_rng(20240601)
    per_tau = 150
    tau = np.repeat(CONVERGED_TAU, per_tau)
    albedo = rng.uniform(0.3, 1.0, tau.size)
    g = rng.uniform(-0.9, 0.9, tau.size)
    params = LeafParams(tau * (1 - albedo), tau * albedo, g)
    result = forward(params, cache=RenderCache(tmp_path), workers=1)
    exact = slab_single_scattering(params)

    print()
    for name in ("reflectance", "transmittance"):
        rendered = getattr(result, name)
        truth = getattr(exact, name)
        # Values well inside the normal half range (>= 1e-3, 16x the smallest
        # normal half): no subnormal outputs, where rounding is absolute.
        kept = truth >= 1e-3
        half = rendered.astype(np.float16)
        assert np.array_equal(half.astype(np.float64), rendered), "output is not half floats"
        up = np.nextafter(half, np.float16(np.inf)).astype(np.float64) - rendered
        down = rendered - np.nextafter(half, np.float16(0)).astype(np.float64)
        low = (rendered - down / 2) / truth - 1
        high = (rendered + up / 2) / truth - 1
        relative = np.abs(rendered / truth - 1)
        for t in CONVERGED_TAU:
            sel = (tau == t) & kept
            assert sel.sum() >= per_tau // 2, (name, t, int(sel.sum()))
            d_low, d_high = low[sel].max(), high[sel].min()
            print(
                f"{name} tau={t:<5g} discretisation d in [{d_low:+.2e}, {d_high:+.2e}], "
                f"max |rel error| {relative[sel].max():.3e} (half bound {HALF_REL:.3e})"
            )
            assert d_low <= d_high + FLOAT32_SLACK, (name, t, d_low, d_high)
            d_max = max(abs(d_low), abs(d_high))
            assert d_max <= CONVERGED_DISCRETISATION, (name, t, d_max)
            assert np.all(relative[sel] <= HALF_REL + d_max + FLOAT32_SLACK), (name, t)


# --------------------------------------------------------------------------
# 7. Parameters never reach POV-Ray as text.
# --------------------------------------------------------------------------


#: Values that are not real numbers, or not finite: refused for every field.
NOT_FINITE_REAL_NUMBERS = {
    "injection text": "1 } #system",
    "numeric text": "0.1",
    "bytes": b"0.1",
    "text in a list": ["0.1", 0.2],
    "injection in a list": [0.1, "1 } #system"],
    "text array": np.array(["0.1"]),
    "None": None,
    "None in a list": [None],
    "complex": 1j,
    "complex in a list": [0.1, 1 + 0j],
    "object": object(),
    "bool": True,
    "bool in a list": [0.1, False],
    "numpy bool": np.bool_(True),
    "bool array": np.array([True, False]),
    "nan": math.nan,
    "nan in a list": [0.1, math.nan],
    "nan in an array": np.array([0.1, np.nan]),
    "inf": math.inf,
    "-inf": -math.inf,
    "inf in an array": np.array([1.0, np.inf]),
    "empty": [],
    "int too large for a float": 10**400,
}
#: Negative numbers: refused for the coefficients and the thickness (not for g).
NEGATIVE = {"-0.5": -0.5, "tiny negative in a list": [0.1, -1e-300], "negative int": -1}


@pytest.mark.parametrize("bad", NOT_FINITE_REAL_NUMBERS.values(), ids=NOT_FINITE_REAL_NUMBERS.keys())
@pytest.mark.parametrize("field", ["sigma_a", "sigma_s", "g", "thickness"])
def test_leaf_params_refuse_non_numbers(field, bad):
    kwargs = {"sigma_a": 0.1, "sigma_s": 0.2, "g": 0.0, "thickness": 1.0, field: bad}
    with pytest.raises(ParameterError):
        LeafParams(**kwargs)


@pytest.mark.parametrize("bad", NEGATIVE.values(), ids=NEGATIVE.keys())
@pytest.mark.parametrize("field", ["sigma_a", "sigma_s", "thickness"])
def test_leaf_params_refuse_negatives(field, bad):
    kwargs = {"sigma_a": 0.1, "sigma_s": 0.2, "g": 0.0, "thickness": 1.0, field: bad}
    with pytest.raises(ParameterError):
        LeafParams(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"g": 0.995},
        {"g": -0.995},
        {"g": 1.0},
        {"g": [0.0, -1.0]},
        {"thickness": 0.0},
        {"thickness": -1.0},
        {"sigma_a": MAX_OPTICAL_THICKNESS, "sigma_s": 1e-9},
        {"sigma_a": 30.0, "sigma_s": 30.0},
        {"sigma_a": 10.0, "thickness": 6.0},
        {"sigma_a": [0.1, 0.2], "sigma_s": [0.1, 0.2, 0.3]},  # shapes do not broadcast
    ],
    ids=repr,
)
def test_leaf_params_refuse_out_of_bounds(kwargs):
    full = {"sigma_a": 0.1, "sigma_s": 0.2, "g": 0.0, "thickness": 1.0, **kwargs}
    with pytest.raises(ParameterError):
        LeafParams(**full)


def test_leaf_params_accept_the_bounds():
    p = LeafParams(
        [0.0, MAX_OPTICAL_THICKNESS, 0],
        [0.0, 0.0, MAX_OPTICAL_THICKNESS],
        [MAX_ABS_ASYMMETRY, -MAX_ABS_ASYMMETRY, 0],
        [1.0, 1.0, 1.0],
    )
    assert p.optical_thickness.tolist() == [0.0, MAX_OPTICAL_THICKNESS, MAX_OPTICAL_THICKNESS]
    assert p.g.dtype == np.float64 and not p.g.flags.writeable


@pytest.mark.parametrize(
    "kwargs",
    [
        {"method": 2.0},
        {"intervals": 100.0},
        {"samples": "3"},
        {"samples": "3 } #system"},
        {"aa_level": None},
        {"method": True},
        {"intervals": np.bool_(True)},
        {"intervals": np.float64(100)},
        {"method": 0},
        {"method": 4},
        {"intervals": 0},
        {"intervals": 257},
        {"samples": 0},
        {"samples": 1001},
        {"aa_level": 0},
        {"aa_level": 9},
        {"intervals": -100},
    ],
    ids=repr,
)
def test_media_quality_refuses_non_integers_and_out_of_range(kwargs):
    with pytest.raises(ParameterError):
        MediaQuality(**kwargs)


def test_media_quality_accepts_integer_bounds_and_declares_them_as_integers():
    tiles = pack_tiles(LeafParams(0.1, 0.2))
    for quality, declared in (
        (MediaQuality(method=1, intervals=1, samples=1, aa_level=1), ["1", "1", "1", "1"]),
        (MediaQuality(method=3, intervals=256, samples=1000, aa_level=8), ["3", "256", "1000", "8"]),
        (MediaQuality(method=np.int64(3), intervals=np.int32(7)), ["3", "7", "3", "1"]),  # numpy integers
    ):
        scalars, _ = _parse_include(batch_include(tiles, quality))
        assert [scalars[f"Media{name}"] for name in ("Method", "Intervals", "Samples", "AALevel")] == declared


_NUMBER = r"-?\d+(?:\.\d+)?(?:e[+-]?\d+)?"
#: The include's one comment line: taken from a fixed input, and required to be
#: the same for every input (so no parameter text can reach it).
_HEADER = batch_include(pack_tiles(LeafParams(0.1, 0.2)), MediaQuality()).split("\n", 1)[0]
_SCALAR = re.compile(rf"#declare ([A-Za-z]+) = ({_NUMBER});")
_ARRAY = re.compile(r"#declare ([A-Za-z]+) = array\[(\d+)\] \{\n(.*?)\n\};", re.S)
_VECTOR_ROW = re.compile(rf"  <({_NUMBER}), ({_NUMBER}), ({_NUMBER})>")
_SCALAR_ROW = re.compile(rf"  ({_NUMBER})")


def test_include_header_is_a_comment_without_digits():
    assert _HEADER.startswith("//") and not re.search(r"\d", _HEADER)


def _parse_include(text: str) -> tuple[dict[str, str], dict[str, list[list[str]]]]:
    """Scalars and arrays of a batch include; fails on anything else."""
    assert text.endswith("\n")
    assert text.startswith(_HEADER + "\n"), "first line must be the input-independent comment"
    body = text[len(_HEADER) + 1 :]
    scalars, arrays = {}, {}
    position = 0
    while position < len(body):
        for pattern in (_SCALAR, _ARRAY):
            match = pattern.match(body, position)
            if match:
                break
        assert match, f"unexpected text in batch include: {body[position:position + 80]!r}"
        if pattern is _SCALAR:
            scalars[match.group(1)] = match.group(2)
        else:
            rows = match.group(3).split(",\n")
            assert len(rows) == int(match.group(2))
            parsed = []
            for row in rows:
                row_match = _VECTOR_ROW.fullmatch(row) or _SCALAR_ROW.fullmatch(row)
                assert row_match, f"unexpected array row {row!r}"
                parsed.append(list(row_match.groups()))
            arrays[match.group(1)] = parsed
        position = match.end()
        assert body[position] == "\n"
        position += 1
    return scalars, arrays


# Valid LeafParams: coefficients up to 10 and thickness up to 1 keep
# tau <= 20; floats() also draws subnormals, zeros and long mantissas.
_coefficient = st.floats(min_value=0.0, max_value=10.0, allow_nan=False)
_asymmetry = st.floats(min_value=-MAX_ABS_ASYMMETRY, max_value=MAX_ABS_ASYMMETRY)
_thickness = st.floats(min_value=0.0, max_value=1.0, exclude_min=True)
_leaf = st.tuples(_coefficient, _coefficient, _asymmetry, _thickness)
_quality = st.builds(
    MediaQuality,
    method=st.integers(1, 3),
    intervals=st.integers(1, 256),
    samples=st.integers(1, 1000),
    aa_level=st.integers(1, 8),
)


@settings(max_examples=200, deadline=None)
@given(leaves=st.lists(_leaf, min_size=1, max_size=12), quality=_quality)
def test_batch_include_is_only_declares_of_round_trip_numbers(leaves, quality):
    sigma_a, sigma_s, g, thickness = (list(c) for c in zip(*leaves))
    params = LeafParams(sigma_a, sigma_s, g, thickness)
    tiles = pack_tiles(params)
    text = batch_include(tiles, quality)

    # Character level: nothing but a declare's letters, digits, number signs and
    # punctuation once the fixed header comment is removed.
    body = text[len(_HEADER) + 1 :]
    assert re.fullmatch(r"[#A-Za-z\[\]{}<>=;,.\d+\- \n]*", body), body
    for word in re.findall(r"[A-Za-z]+", body):
        assert word in {
            "declare", "array", "e", "TileCount", "MediaMethod", "MediaIntervals",
            "MediaSamples", "MediaAALevel", "AbsorptionDepth", "ScatteringDepth", "Asymmetry",
        }, word

    scalars, arrays = _parse_include(text)
    assert scalars == {
        "TileCount": str(tiles.tile_count),
        "MediaMethod": str(quality.method),
        "MediaIntervals": str(quality.intervals),
        "MediaSamples": str(quality.samples),
        "MediaAALevel": str(quality.aa_level),
    }
    assert set(arrays) == {"AbsorptionDepth", "ScatteringDepth", "Asymmetry"}
    # Every number round-trips to the packed float, to the bit.
    for name, packed in (
        ("AbsorptionDepth", tiles.absorption_depth),
        ("ScatteringDepth", tiles.scattering_depth),
        ("Asymmetry", tiles.asymmetry[:, None]),
    ):
        parsed = np.array([[float(v) for v in row] for row in arrays[name]])
        assert parsed.shape == packed.shape
        assert np.array_equal(parsed.view(np.int64), packed.astype(np.float64).view(np.int64)), name
