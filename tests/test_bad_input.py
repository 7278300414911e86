"""Bad input: every case is refused with an error naming file, line and problem.

The spectra readers' single-format cases are in tests/test_spectra.py; this file
adds the parameter CSV reader, the coefficient-table wavelength range, the
command line (non-zero exit, nothing in results/ or the cache), and property
tests for the readers and for the parameters-to-scene path.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from harness.io import params_csv as params_module
from harness.cli import main
from harness.io.params_csv import read_params_csv
from harness.model.params import MAX_ABS_ASYMMETRY, LeafParams, ParameterError
from harness.scene.batch import MediaQuality, batch_include, pack_tiles
from harness.io.spectra import R_PLUS_T_TOLERANCE, SpectraError, read_spectra

HEADER = "sigma_a,sigma_s,g\n"

# (id, file bytes, 1-based line or None where no one line is at fault, message fragment)
BAD_PARAM_FILES = [
    ("empty", b"", None, "file is empty"),
    ("blank_lines_only", b"  \n\n \n", None, "file is empty"),
    ("header_only", HEADER.encode(), 1, "no data rows"),
    ("missing_column", b"sigma_a,g\n1,0\n", 1, "missing column(s) sigma_s"),
    ("repeated_column", b"sigma_a,sigma_a,sigma_s,g\n1,2,3,0\n", 1, "column 'sigma_a' appears 2 times"),
    ("unknown_column", b"sigma_a,sigma_s,g,thicknes\n1,2,0,1\n", 1, "unknown column 'thicknes'"),
    ("short_row", (HEADER + "1,2,0\n1,2\n").encode(), 3, "row has 2 fields, header has 3"),
    ("long_row", (HEADER + "1,2,0,4\n").encode(), 2, "row has 4 fields, header has 3"),
    ("unclosed_quote", (HEADER + '"1,2,0\n').encode(), 2, "malformed CSV"),
    ("sdl_injection", (HEADER + "1 } #system,2,0\n").encode(), 2, "sigma_a is not a number: '1 } #system'"),
    ("sdl_declare", (HEADER + '1,2,0 #declare X = "a"\n').encode(), 2, "g is not a number"),
    ("text", (HEADER + "1,abc,0\n").encode(), 2, "sigma_s is not a number: 'abc'"),
    ("empty_cell", (HEADER + "1,,0\n").encode(), 2, "sigma_s is not a number: ''"),
    ("nan", (HEADER + "nan,2,0\n").encode(), 2, "sigma_a is not a number: 'nan'"),
    ("infinity", (HEADER + "1,inf,0\n").encode(), 2, "sigma_s is not a number: 'inf'"),
    ("minus_infinity", (HEADER + "1,2,-Infinity\n").encode(), 2, "g is not a number: '-Infinity'"),
    ("overflow", (HEADER + "1e400,2,0\n").encode(), 2, "sigma_a '1e400' is too large for a float"),
    ("underscore_digits", (HEADER + "1_000,2,0\n").encode(), 2, "is not a number: '1_000'"),
    ("hex", (HEADER + "0x1,2,0\n").encode(), 2, "is not a number: '0x1'"),
    ("negative", (HEADER + "1,2,0\n-1,2,0\n").encode(), 3, "sigma_a must be >= 0; got -1.0"),
    ("g_above_bound", (HEADER + "1,2,1.5\n").encode(), 2, "g must lie in [-0.99, 0.99]; got 1.5"),
    ("zero_thickness", b"sigma_a,sigma_s,g,thickness\n1,2,0,0\n", 2, "thickness must be > 0"),
    ("tau_above_bound", (HEADER + "1,2,0\n10,11,0\n").encode(), 3, "optical thickness"),
    ("not_utf8", (HEADER + "1,2,0\n1,\xff,0\n").encode("latin-1"), 3, "not UTF-8 text"),
    ("nul_byte", (HEADER + "1,2,0\n1,2\x00,0\n").encode(), 3, "NUL byte"),
]


def _write(tmp_path: Path, data: bytes, name: str = "leaves.csv") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _refused_at(path: Path, line: int | None, message: str):
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    return pytest.raises(ParameterError, match="^" + re.escape(where) + ".*" + re.escape(message))


# --- the parameter CSV reader -----------------------------------------------------


@pytest.mark.parametrize("data, line, message", [c[1:] for c in BAD_PARAM_FILES], ids=[c[0] for c in BAD_PARAM_FILES])
def test_params_csv_refused_at_its_line(tmp_path, data, line, message):
    path = _write(tmp_path, data)
    with _refused_at(path, line, message):
        read_params_csv(path)


def test_params_csv_accepts_bom_crlf_blank_lines_and_any_column_order(tmp_path):
    path = _write(tmp_path, b"\xef\xbb\xbf g ,thickness,sigma_s,sigma_a\r\n0.5,2,1e-1,+1\r\n\r\n-0.25,.5,0,0.\r\n\r\n")
    p = read_params_csv(path)
    np.testing.assert_array_equal(p.sigma_a, [1.0, 0.0])
    np.testing.assert_array_equal(p.sigma_s, [0.1, 0.0])
    np.testing.assert_array_equal(p.g, [0.5, -0.25])
    np.testing.assert_array_equal(p.thickness, [2.0, 0.5])


def test_params_csv_thickness_defaults_to_one(tmp_path):
    p = read_params_csv(_write(tmp_path, (HEADER + "1,2,0\n").encode()))
    np.testing.assert_array_equal(p.thickness, [1.0])


def test_params_csv_over_the_size_cap_is_refused_unread(tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as handle:  # sparse: nothing is written, nothing may be read
        handle.truncate(params_module.MAX_PARAMS_FILE_BYTES + 1)
    with _refused_at(path, None, f"larger than the {params_module.MAX_PARAMS_FILE_BYTES}-byte cap"):
        read_params_csv(path)


@pytest.mark.parametrize("kind", ["missing", "directory"])
def test_params_csv_unreadable_path(tmp_path, kind):
    path = tmp_path / "leaves.csv"
    if kind == "directory":
        path.mkdir()
    with _refused_at(path, None, "cannot read file"):
        read_params_csv(path)


# --- the command line: non-zero exit, nothing partial anywhere --------------------

@pytest.mark.parametrize("data", [pytest.param(c[1], id=c[0]) for c in BAD_PARAM_FILES])
def test_cli_refuses_bad_params_and_leaves_nothing(tmp_path, capsys, data):
    path = _write(tmp_path, data)
    results, cache = tmp_path / "results", tmp_path / "cache"
    assert main(["forward", str(path), "--results", str(results), "--cache", str(cache)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(path) in err, err
    assert not results.exists() or not any(results.iterdir())
    assert not cache.exists()  # nothing rendered, nothing cached


# --- the coefficient table's wavelength range ---------------------------------------

TABLE = (400.0, 2450.0)  # e.g. the span of a PROSPECT-style absorption coefficient table


@pytest.mark.parametrize(
    "name, text, line",
    [
        ("x.csv", "wavelength_nm,reflectance,transmittance\n400,0.1,0.1\n2451,0.1,0.1\n", 3),
        ("x.csv", "wavelength_nm,reflectance,transmittance\n399.5,0.1,0.1\n400,0.1,0.1\n", 2),
        ("x.toml", "wlrt = [\n  [400, 0.1, 0.1],\n  [2500, 0.1, 0.1],\n]\n", 3),
        ("x.csvy", "#---\n#spectra_types: [R, T]\n#---\nwavelengths,a.001,a.002\n350,0.1,0.1\n", 5),
    ],
)
def test_wavelength_outside_the_coefficient_table(tmp_path, name, text, line):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(SpectraError, match=re.escape(f"{path}:{line}: wavelength ") + r".* nm is outside "
                       r"the coefficient table's 400-2450 nm"):
        read_spectra(path, wavelength_range_nm=TABLE)
    assert read_spectra(path).wavelength_nm.size >= 1  # without a table the same file reads


def test_wavelength_range_at_the_table_edges_is_accepted(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("wavelength_nm,reflectance,transmittance\n400,0.1,0.1\n2450,0.1,0.1\n")
    np.testing.assert_array_equal(read_spectra(path, wavelength_range_nm=TABLE).wavelength_nm, TABLE)


@pytest.mark.parametrize("bad", [(500, 400), (0, 400), (400, float("nan")), (400,), "400-2450"])
def test_unusable_wavelength_range_is_a_value_error(tmp_path, bad):
    path = tmp_path / "x.csv"
    path.write_text("wavelength_nm,reflectance,transmittance\n400,0.1,0.1\n")
    with pytest.raises(ValueError, match="wavelength_range_nm"):
        read_spectra(path, wavelength_range_nm=bad)


# --- property tests: the readers --------------------------------------------------------

_settings = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

#: A valid spectrum: increasing wavelengths inside TABLE, R and T with R + T <= 1.
_spectrum = st.integers(min_value=1, max_value=25).flatmap(
    lambda n: st.tuples(
        st.lists(st.floats(TABLE[0], TABLE[1]), min_size=n, max_size=n, unique=True).map(sorted),
        st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=n, max_size=n),
    )
)

#: One bad value put into a row: fault -> (R, T) of that row, or None where the
#: wavelength is the fault, and the text the error must contain.
_FAULTS = {
    "negative R": ((-0.01, 0.1), "negative reflectance"),
    "negative T": ((0.1, -0.5), "negative transmittance"),
    "R above 1": ((1.25, 0.0), "reflectance 1.25 above 1"),
    "T above 1": ((0.0, 1.5), "transmittance 1.5 above 1"),
    "R + T above 1": ((0.6, 0.42 + R_PLUS_T_TOLERANCE), "above 1 + 0.01"),
    "NaN": (("nan", 0.1), "non-finite"),
    "infinity": ((0.1, "inf"), "non-finite"),
    "text": (("1 } #system", 0.1), "non-numeric"),
    "duplicate wavelength": (None, "duplicate wavelength"),
    "unsorted wavelength": (None, "not increasing"),
    "outside the table": (None, "outside the coefficient table"),
}


def _inject(rows: list, fault: str, data) -> int | None:
    """Put ``fault`` into one row drawn by ``data`` (keeping every other row valid); its index."""
    n = len(rows)
    if fault == "outside the table":  # first or last row, so the order stays increasing
        k = data.draw(st.sampled_from([0, n - 1]), label="row")
        rows[k] = (TABLE[0] - 1 if k == 0 else TABLE[1] + 1, 0.1, 0.1)
        return k
    if fault in ("duplicate wavelength", "unsorted wavelength"):
        if n < 2:
            return None
        k = data.draw(st.integers(1, n - 1), label="row")
        wl = rows[k - 1][0] if fault == "duplicate wavelength" else rows[k - 1][0] - 0.5
        if wl < TABLE[0]:
            return None
        rows[k] = (wl, 0.1, 0.1)
        return k
    k = data.draw(st.integers(0, n - 1), label="row")
    rows[k] = (rows[k][0], *_FAULTS[fault][0])
    return k


def _cell(value) -> str:
    return value if isinstance(value, str) else repr(float(value))


def _toml_cell(value) -> str:
    return {"inf": "inf", "nan": "nan"}.get(value, f'"{value}"') if isinstance(value, str) else repr(float(value))


def _write_spectra(path: Path, rows) -> int:
    """Write ``rows`` of (wl, R, T) in the format of ``path``'s suffix; return the first row's line."""
    if path.suffix == ".toml":
        body = "\n".join(f"  [{', '.join(_toml_cell(v) for v in row)}]," for row in rows)
        path.write_text(f"wlrt = [\n{body}\n]\n")
        return 2
    header = "wavelength_nm,reflectance,transmittance\n"
    skip = 1
    if path.suffix == ".csvy":
        header = "#---\n#spectra_types: [R, T]\n#---\nwavelengths,leaf.001,leaf.002\n"
        skip = 4
    path.write_text(header + "".join(",".join(_cell(v) for v in row) + "\n" for row in rows))
    return skip + 1


def _valid_rows(example):
    wl, pairs = example
    return [(w, r, s * (1 - r)) for w, (r, s) in zip(wl, pairs)]


@_settings
@given(example=_spectrum, suffix=st.sampled_from([".csv", ".csvy", ".toml"]))
def test_valid_spectra_round_trip_in_every_format(tmp_path, example, suffix):
    rows = _valid_rows(example)
    path = tmp_path / f"leaf{suffix}"
    _write_spectra(path, rows)
    s = read_spectra(path, wavelength_range_nm=TABLE)
    np.testing.assert_array_equal(np.column_stack([s.wavelength_nm, s.reflectance, s.transmittance]), rows)


@_settings
@given(
    example=_spectrum,
    suffix=st.sampled_from([".csv", ".csvy", ".toml"]),
    fault=st.sampled_from(sorted(_FAULTS)),
    data=st.data(),
)
def test_one_bad_value_anywhere_is_reported_at_its_line(tmp_path, example, suffix, fault, data):
    rows = _valid_rows(example)
    k = _inject(rows, fault, data)
    assume(k is not None)
    path = tmp_path / f"leaf{suffix}"
    line = _write_spectra(path, rows) + k
    message = _FAULTS[fault][1]
    with pytest.raises(SpectraError, match="^" + re.escape(f"{path}:{line}: ") + ".*" + re.escape(message)):
        read_spectra(path, wavelength_range_nm=TABLE)


# --- property tests: parameters to scene --------------------------------------------------

_number_text = st.floats(allow_nan=False, allow_infinity=False).map(repr)
#: Cell text: numbers, near-numbers, and POV-Ray scene language fragments.
_cell_text = st.one_of(
    _number_text,
    st.integers(-30, 30).map(str),
    st.text(alphabet="0123456789.eE+-_ xnaifINF#{}()';<>=/\\declarsytem", max_size=16),
    st.sampled_from(["1 } #system", "#declare", "0 #end", "1e400", "nan", "inf", "0x10", "1_0", ".", "-", "+.e1"]),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cells=st.lists(st.tuples(_cell_text, _cell_text, _cell_text), min_size=1, max_size=6))
def test_params_text_reaches_a_scene_only_as_the_numbers_it_spells(tmp_path, cells):
    """From CSV text to batch.inc: refused with a ParameterError naming the file, or
    accepted only when every cell is a plain decimal number, and then the scene
    include is exactly the one built from those floats -- the spelling never matters."""
    path = tmp_path / "leaves.csv"
    path.write_text(HEADER + "".join(",".join(row) + "\n" for row in cells))
    try:
        p = read_params_csv(path)
    except ParameterError as err:
        assert str(err).startswith(f"{path}")
        return
    kept = [row for row in cells if any(cell.strip() for cell in row)]  # blank lines are skipped
    floats = np.array([[float(c) for c in row] for row in kept])
    for row in kept:
        for cell in row:
            assert re.fullmatch(r"\s*[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\s*", cell), cell
    direct = LeafParams(floats[:, 0], floats[:, 1], floats[:, 2])
    for name in ("sigma_a", "sigma_s", "g", "thickness"):
        assert np.array_equal(getattr(p, name), getattr(direct, name))
    quality = MediaQuality()
    assert batch_include(pack_tiles(p), quality) == batch_include(pack_tiles(direct), quality)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    leaves=st.lists(
        st.tuples(st.floats(0, 10), st.floats(0, 10), st.floats(-MAX_ABS_ASYMMETRY, MAX_ABS_ASYMMETRY),
                  st.floats(1e-300, 1.0)),
        min_size=1,
        max_size=10,
    )
)
def test_params_csv_round_trips_every_valid_float_to_the_bit(tmp_path, leaves):
    path = tmp_path / "leaves.csv"
    path.write_text("sigma_a,sigma_s,g,thickness\n" + "".join(",".join(map(repr, row)) + "\n" for row in leaves))
    p = read_params_csv(path)
    expected = np.array(leaves, dtype=np.float64)
    got = np.column_stack([p.sigma_a, p.sigma_s, p.g, p.thickness])
    assert np.array_equal(got.view(np.int64), expected.view(np.int64))


def test_albedo_is_zero_for_an_empty_slab():
    from harness.model.params import LeafParams

    p = LeafParams(sigma_a=[0.0, 1.0, 0.0], sigma_s=[0.0, 3.0, 2.0], g=0.0)
    assert p.albedo.tolist() == [0.0, 0.75, 1.0]
