"""Tests for harness.io.spectra: readers for ANGERS csvy, plain CSV and HyperBlend TOML."""

from __future__ import annotations

import math
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.io import spectra
from harness.io.spectra import (
    R_PLUS_T_TOLERANCE,
    Spectra,
    SpectraError,
    read_angers,
    read_angers_metadata,
    read_spectra,
)

ANGERS_DIR = Path(
    os.environ.get("ANGERS_DIR", Path(__file__).resolve().parents[2] / "shared/data/angers")
)
needs_angers = pytest.mark.skipif(
    not (ANGERS_DIR / "metadata.csvy").is_file(),
    reason=f"ANGERS data not found at {ANGERS_DIR} (set ANGERS_DIR to its folder)",
)

ANGERS_HEADER = """\
#---
#spectra_types:
#- R
#- T
#resources:
#  fields:
#  - name: wavelengths
#    type: integer
#
#---
"""

METADATA_HEADER = """\
#---
#resources:
#  fields:
#  - name: leaf_chltot_per_area
#    type: number
#  - name: leaf_anth_per_area
#    type: integer
#  - name: observation_id
#    type: string
#  - name: is_experiment
#    type: boolean
#---
leaf_chltot_per_area,leaf_anth_per_area,observation_id,is_experiment
"""


# --- writers used by the tests ------------------------------------------------


COLUMNS = ("wavelength_nm", "reflectance", "transmittance")


def write_csv(path: Path, wl, r, t, order=COLUMNS) -> Path:
    """Write a plain spectra CSV with columns in ``order`` (exact float repr)."""
    columns = {"wavelength_nm": wl, "reflectance": r, "transmittance": t}
    rows = [",".join(order)]
    rows += [",".join(repr(float(columns[name][i])) for name in order) for i in range(len(wl))]
    path.write_text("\n".join(rows) + "\n")
    return path


def write_toml(path: Path, wl, r, t) -> Path:
    """Write a HyperBlend target TOML file, one row per line."""
    rows = [f"  [{float(a)!r}, {float(b)!r}, {float(c)!r}]," for a, b, c in zip(wl, r, t)]
    path.write_text("wlrt = [\n" + "\n".join(rows) + "\n]\n")
    return path


def write_angers(path: Path, rows: str, leaf="an03r9999", header=ANGERS_HEADER) -> Path:
    """Write an ANGERS-style csvy leaf file with the given CSV data rows."""
    path.write_text(f"{header}wavelengths,{leaf}.001,{leaf}.002\n{rows}")
    return path


def raises_at(path: Path, line: int | None, problem: str):
    """pytest.raises for a SpectraError at ``path:line`` whose text contains ``problem``."""
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    return pytest.raises(SpectraError, match="^" + re.escape(where) + ".*" + re.escape(problem))


GOOD_CSV = "wavelength_nm,reflectance,transmittance\n400,0.05,0.01\n401,0.06,0.02\n"


# --- reading valid files --------------------------------------------------------


def test_plain_csv(tmp_path):
    path = tmp_path / "leaf7.csv"
    path.write_text(GOOD_CSV)
    s = read_spectra(path)
    assert isinstance(s, Spectra)
    np.testing.assert_array_equal(s.wavelength_nm, [400, 401])
    np.testing.assert_array_equal(s.reflectance, [0.05, 0.06])
    np.testing.assert_array_equal(s.transmittance, [0.01, 0.02])
    assert s.sample_id == "leaf7"
    assert s.source == str(path)
    assert s.metadata == {}
    for array in (s.wavelength_nm, s.reflectance, s.transmittance):
        assert array.dtype == np.float64
        assert not array.flags.writeable


def test_csv_column_order_extra_columns_crlf_and_blank_lines(tmp_path):
    path = tmp_path / "x.csv"
    path.write_bytes(
        b"\xef\xbb\xbfnote, transmittance ,wavelength_nm,reflectance\r\n"
        b"a,0.01,400,0.05\r\n\r\nb,0.02,401,0.06\r\n\r\n"
    )
    s = read_spectra(path)
    np.testing.assert_array_equal(s.wavelength_nm, [400, 401])
    np.testing.assert_array_equal(s.reflectance, [0.05, 0.06])
    np.testing.assert_array_equal(s.transmittance, [0.01, 0.02])


def test_empty_cell_is_missing_value(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("wavelength_nm,reflectance,transmittance\n400,,0.01\n401,0.06,\n")
    s = read_spectra(path)
    np.testing.assert_array_equal(np.isnan(s.reflectance), [True, False])
    np.testing.assert_array_equal(np.isnan(s.transmittance), [False, True])


def test_toml(tmp_path):
    path = tmp_path / "target.toml"
    path.write_text("# HyperBlend target\nwlrt = [[400, 0.05, 0.01], [401.5, 0.06, 0.02]]\n")
    s = read_spectra(path)
    np.testing.assert_array_equal(s.wavelength_nm, [400, 401.5])
    np.testing.assert_array_equal(s.reflectance, [0.05, 0.06])
    assert s.sample_id == "target"
    assert s.metadata == {}


def test_angers_csvy(tmp_path):
    path = write_angers(tmp_path / "renamed.csvy", "400,0.0334,0.0082\n401,0.0332,5e-04\n")
    s = read_spectra(path)
    assert s.sample_id == "an03r9999"
    np.testing.assert_array_equal(s.transmittance, [0.0082, 0.0005])
    assert s.metadata == {}


def test_r_plus_t_within_tolerance_is_accepted(tmp_path):
    path = tmp_path / "x.csv"
    t = 0.5 + R_PLUS_T_TOLERANCE / 2
    path.write_text(f"wavelength_nm,reflectance,transmittance\n800,0.5,{t}\n")
    assert read_spectra(path).reflectance[0] == 0.5


# --- one test per bad input ---------------------------------------------------------


# Small bad files, each refused with the file and line named: (file name, text,
# 1-based line or None where no one line is at fault, message fragment).
BAD_FILES = [
    pytest.param('x.txt', GOOD_CSV, None, "unknown spectra format '.txt'", id='unknown_suffix'),
    pytest.param('x.csv', "wavelength_nm,reflectance,transmittance\n\n", 1, "no data rows", id='csv_header_without_rows'),
    pytest.param('x.csvy', ANGERS_HEADER, None, "no column header", id='csvy_yaml_header_only'),
    pytest.param('x.toml', "\nwlrt = []\n", 2, "non-empty array", id='toml_empty_array'),
    pytest.param('x.csv', "wavelength_nm,reflectance,reflectance,transmittance\n400,0.1,0.1,0.1\n", 1, "2 columns named 'reflectance'", id='csv_duplicate_column'),
    pytest.param('x.csvy', ANGERS_HEADER + "wavelengths,an03r9999.001\n400,0.1\n", 11, "missing column 'an03r9999.002'", id='csvy_missing_transmittance_column'),
    pytest.param('x.csvy', ANGERS_HEADER + "wavelengths,an03r9999.002\n400,0.1\n", 11, "expected one reflectance column", id='csvy_missing_reflectance_column'),
    pytest.param('x.toml', "rt = [[400, 0.1, 0.1]]\n", None, "missing key 'wlrt'", id='toml_missing_key'),
    pytest.param('x.csv', GOOD_CSV + ",0.1,0.1\n", 4, "column 'wavelength_nm': non-numeric value ''", id='csv_empty_wavelength'),
    pytest.param('x.toml', 'wlrt = [\n  [400, 0.1, 0.1],\n  [401, "0.1", 0.1],\n]\n', 3, "wlrt row 2: non-numeric reflectance '0.1'", id='toml_non_numeric'),
    pytest.param('x.toml', "wlrt = [[400, true, 0.1]]\n", 1, "non-numeric reflectance True", id='toml_boolean_is_not_numeric'),
    pytest.param('x.toml', '"\\u0077lrt" = [[400, 2.0, 0.0]]\n', None, "reflectance 2 above 1 at 400 nm", id='toml_key_spelled_with_escape_has_no_line'),
    pytest.param('x.toml', "wlrt = [\n  [400, 0.1, 0.1],,\n]\n", 2, "invalid TOML", id='malformed_toml'),
    pytest.param('x.toml', "wlrt = [\n  [400, 0.1, 0.1],\n", 3, "invalid TOML", id='unclosed_toml'),
    pytest.param('x.csv', GOOD_CSV + '402,"0.1,0.1\n403,0.1,0.1\n', 4, "malformed CSV: unexpected end of data", id='csv_unclosed_quote'),
    pytest.param('x.csv', GOOD_CSV + '402,"0.1"x,0.1\n', 4, "malformed CSV: ',' expected after '\"'", id='csv_text_after_quote'),
    pytest.param('x.csvy', ANGERS_HEADER + 'wavelengths,a.001,a.002\n400,"0.1\n",0.1\n', 12, "quoted field opened on line 12 is not closed on it", id='csvy_quote_spanning_lines'),
    pytest.param('x.csv', GOOD_CSV + "402," + "1" * 200_000 + ",0.1\n", 4, "malformed CSV: field larger than field limit", id='csv_field_over_limit'),
]


@pytest.mark.parametrize("name, text, line, message", BAD_FILES)
def test_bad_file_is_refused_at_its_line(tmp_path, name, text, line, message):
    path = tmp_path / name
    path.write_text(text)
    with raises_at(path, line, message):
        read_spectra(path)


def test_missing_file(tmp_path):
    path = tmp_path / "absent.csv"
    with raises_at(path, None, "cannot read file"):
        read_spectra(path)


@pytest.mark.parametrize("suffix", [".csv", ".csvy", ".toml"])
@pytest.mark.parametrize("text", ["", "\n\n  \n"])
def test_empty_file(tmp_path, suffix, text):
    path = tmp_path / f"x{suffix}"
    path.write_text(text)
    with raises_at(path, None, "file is empty"):
        read_spectra(path)


def test_csvy_header_without_rows(tmp_path):
    path = write_angers(tmp_path / "x.csvy", "")
    with raises_at(path, 11, "no data rows"):
        read_spectra(path)


@pytest.mark.parametrize("column", ["wavelength_nm", "reflectance", "transmittance"])
def test_csv_missing_column(tmp_path, column):
    names = [c for c in COLUMNS if c != column]
    path = tmp_path / "x.csv"
    path.write_text(",".join(names) + "\n1,0.1\n")
    with raises_at(path, 1, f"missing column '{column}'"):
        read_spectra(path)


@pytest.mark.parametrize("row", ["402,0.1", "402,0.1,0.1,0.1"])
def test_csv_unequal_columns(tmp_path, row):
    path = tmp_path / "x.csv"
    path.write_text(GOOD_CSV + row + "\n")
    with raises_at(path, 4, "fields, header has 3"):
        read_spectra(path)


def test_csvy_unequal_columns(tmp_path):
    path = write_angers(tmp_path / "x.csvy", "400,0.1,0.1\n401,0.1\n")
    with raises_at(path, 13, "row has 2 fields"):
        read_spectra(path)


def test_toml_row_wrong_length(tmp_path):
    path = write_toml(tmp_path / "x.toml", [400, 401, 402], [0.1] * 3, [0.1] * 3)
    path.write_text(path.read_text().replace("[402.0, 0.1, 0.1]", "[402.0, 0.1]"))
    with raises_at(path, 4, "wlrt row 3 must be"):
        read_spectra(path)


@pytest.mark.parametrize("cell", ["abc", "0.1.2", "1e", "--1"])
def test_csv_non_numeric(tmp_path, cell):
    path = tmp_path / "x.csv"
    path.write_text(GOOD_CSV + f"402,{cell},0.1\n")
    with raises_at(path, 4, f"column 'reflectance': non-numeric value '{cell}'"):
        read_spectra(path)


@pytest.mark.parametrize("cell", ["nan", "NaN", "inf", "-inf", "Infinity", "1e400"])
def test_csv_non_finite(tmp_path, cell):
    path = tmp_path / "x.csv"
    path.write_text(GOOD_CSV + f"402,0.1,{cell}\n")
    with raises_at(path, 4, "non-finite value"):
        read_spectra(path)


def test_csvy_non_finite(tmp_path):
    path = write_angers(tmp_path / "x.csvy", "400,0.1,0.1\n401,nan,0.1\n")
    with raises_at(path, 13, "non-finite value 'nan'"):
        read_spectra(path)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1" + "0" * 400])
def test_toml_non_finite(tmp_path, value):
    path = tmp_path / "x.toml"
    path.write_text(f"wlrt = [\n  [400, 0.1, 0.1],\n  [{value}, 0.1, 0.1],\n]\n")
    with raises_at(path, 3, "non-finite wavelength_nm"):
        read_spectra(path)


@pytest.mark.parametrize(
    ("row", "problem"),
    [
        ("402,-0.01,0.1", "negative reflectance -0.01 at 402 nm"),
        ("402,0.1,-0.0001", "negative transmittance -0.0001 at 402 nm"),
        ("402,1.2,0", "reflectance 1.2 above 1 at 402 nm"),
        ("402,0,1.0001", "transmittance 1.0001 above 1 at 402 nm"),
        ("402,0.6,0.42", "R + T = 1.02 above 1 + 0.01 at 402 nm"),
    ],
)
def test_csv_bad_values(tmp_path, row, problem):
    path = tmp_path / "x.csv"
    path.write_text(GOOD_CSV + row + "\n")
    with raises_at(path, 4, problem):
        read_spectra(path)


@pytest.mark.parametrize(
    ("row", "problem"),
    [
        ([402, -0.01, 0.1], "negative reflectance"),
        ([402, 0.1, -0.01], "negative transmittance"),
        ([402, 1.5, 0.0], "reflectance 1.5 above 1"),
        ([402, 0.0, 1.5], "transmittance 1.5 above 1"),
        ([402, 0.7, 0.7], "R + T = 1.4 above 1"),
        ([401, 0.1, 0.1], "duplicate wavelength 401 nm"),
        ([399, 0.1, 0.1], "wavelength 399 nm follows 401 nm: not increasing"),
    ],
)
def test_toml_bad_values(tmp_path, row, problem):
    wl, r, t = zip([400, 0.1, 0.1], [401, 0.1, 0.1], row)
    path = write_toml(tmp_path / "x.toml", wl, r, t)
    with raises_at(path, 4, problem):
        read_spectra(path)


@pytest.mark.parametrize(
    ("rows", "line", "problem"),
    [
        ("400,0.1,0.1\n400,0.1,0.1\n", 3, "duplicate wavelength 400 nm"),
        ("400,0.1,0.1\n402,0.1,0.1\n401,0.1,0.1\n", 4, "wavelength 401 nm follows 402 nm"),
        ("0,0.1,0.1\n", 2, "wavelength 0 nm is not positive"),
        ("-400,0.1,0.1\n", 2, "wavelength -400 nm is not positive"),
    ],
)
def test_csv_bad_wavelengths(tmp_path, rows, line, problem):
    path = tmp_path / "x.csv"
    path.write_text("wavelength_nm,reflectance,transmittance\n" + rows)
    with raises_at(path, line, problem):
        read_spectra(path)


def test_csvy_unsorted_wavelengths(tmp_path):
    path = write_angers(tmp_path / "x.csvy", "401,0.1,0.1\n400,0.1,0.1\n")
    with raises_at(path, 13, "not increasing"):
        read_spectra(path)


def test_file_over_size_cap_is_refused_unread(tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as handle:  # sparse: no data is written
        handle.truncate(spectra.MAX_FILE_BYTES + 1)
    with raises_at(path, None, f"larger than the {spectra.MAX_FILE_BYTES}-byte cap"):
        read_spectra(path)


def test_not_utf8(tmp_path):
    path = tmp_path / "x.csv"
    path.write_bytes(GOOD_CSV.encode() + b"402,0.1,\xff\n")
    with raises_at(path, 4, "not UTF-8"):
        read_spectra(path)


def test_nul_byte(tmp_path):
    path = tmp_path / "x.csv"
    path.write_bytes(GOOD_CSV.encode() + b"402,0.1,\x000.1\n")
    with raises_at(path, 4, "column 'transmittance': non-numeric value '\\x000.1'"):
        read_spectra(path)


def test_malformed_yaml_header(tmp_path):
    header = "#---\n#spectra_types: [R, T\n#resources: {}\n#---\n"
    path = write_angers(tmp_path / "x.csvy", "400,0.1,0.1\n", header=header)
    with raises_at(path, 3, "malformed YAML header"):
        read_spectra(path)


def test_yaml_header_not_a_mapping(tmp_path):
    path = write_angers(tmp_path / "x.csvy", "400,0.1,0.1\n", header="#---\n#- R\n#- T\n#---\n")
    with raises_at(path, 1, "YAML header is a list, not a mapping"):
        read_spectra(path)


def test_csvy_spectra_types_must_be_r_then_t(tmp_path):
    header = ANGERS_HEADER.replace("#- R\n#- T", "#- T\n#- R")
    path = write_angers(tmp_path / "x.csvy", "400,0.1,0.1\n", header=header)
    with raises_at(path, None, "spectra_types is ['T', 'R']"):
        read_spectra(path)


# --- ANGERS metadata and directory reader on synthetic files ----------------------


def make_angers_dir(root: Path, leaves: dict[str, str], metadata_rows: str) -> Path:
    """Build a tiny ANGERS-like folder: spectra/<id>.csvy and metadata.csvy."""
    (root / "spectra").mkdir(parents=True)
    for leaf, rows in leaves.items():
        write_angers(root / "spectra" / f"{leaf}.csvy", rows, leaf=leaf)
    (root / "metadata.csvy").write_text(METADATA_HEADER + metadata_rows)
    return root


def test_read_angers_metadata_types(tmp_path):
    path = tmp_path / "metadata.csvy"
    path.write_text(METADATA_HEADER + "12.54,-999,a1,FALSE\n7,3,a2,true\n")
    table = read_angers_metadata(path)
    assert list(table) == ["a1", "a2"]
    assert table["a1"] == {
        "leaf_chltot_per_area": 12.54,
        "leaf_anth_per_area": None,
        "observation_id": "a1",
        "is_experiment": False,
    }
    assert table["a2"]["leaf_anth_per_area"] == 3.0
    assert isinstance(table["a2"]["leaf_chltot_per_area"], float)
    assert table["a2"]["is_experiment"] is True


@pytest.mark.parametrize(
    ("rows", "line", "problem"),
    [
        ("1,2,a1,FALSE\n1,2,a1,FALSE\n", 15, "duplicate observation_id 'a1'"),
        ("1,2,a1,FALSE\nx,2,a2,FALSE\n", 15, "'leaf_chltot_per_area': non-numeric value 'x'"),
        ("1,2,a1,maybe\n", 14, "column 'is_experiment': expected TRUE or FALSE"),
        ("1,2,a1\n", 14, "row has 3 fields, header has 4"),
        ("", 13, "no metadata rows"),
    ],
)
def test_read_angers_metadata_errors(tmp_path, rows, line, problem):
    path = tmp_path / "metadata.csvy"
    path.write_text(METADATA_HEADER + rows)
    with raises_at(path, line, problem):
        read_angers_metadata(path)


def test_read_angers_metadata_needs_observation_id(tmp_path):
    path = tmp_path / "metadata.csvy"
    path.write_text("#---\n#a: 1\n#---\nleaf_id,x\nb,1\n")
    with raises_at(path, 4, "missing column 'observation_id'"):
        read_angers_metadata(path)


def test_read_angers_attaches_metadata_and_filters(tmp_path):
    root = make_angers_dir(
        tmp_path,
        {"a1": "400,0.1,0.2\n401,0.1,0.2\n", "a2": "400,0.3,0.4\n401,0.3,0.4\n"},
        "12.5,-999,a1,FALSE\n30,-999,a2,FALSE\n",
    )
    leaves = read_angers(root)
    assert [s.sample_id for s in leaves] == ["a1", "a2"]
    assert leaves[1].metadata["leaf_chltot_per_area"] == 30.0
    assert leaves[1].source == str(root / "spectra" / "a2.csvy")
    with pytest.raises(TypeError):
        leaves[0].metadata["leaf_chltot_per_area"] = 0  # read-only
    assert [s.sample_id for s in read_angers(root, ids=["a2", "a1"])] == ["a2", "a1"]


def test_read_angers_unknown_id(tmp_path):
    root = make_angers_dir(tmp_path, {"a1": "400,0.1,0.2\n"}, "12.5,-999,a1,FALSE\n")
    with raises_at(root / "spectra", None, "unknown ANGERS id 'nope'"):
        read_angers(root, ids=["a1", "nope"])


def test_read_angers_leaf_without_metadata(tmp_path):
    leaves = {"a1": "400,0.1,0.2\n", "a2": "400,0.1,0.2\n"}
    root = make_angers_dir(tmp_path, leaves, "1,-999,a1,FALSE\n")
    with raises_at(root / "metadata.csvy", None, "no metadata row for 'a2'"):
        read_angers(root)


def test_read_angers_file_naming_another_leaf(tmp_path):
    root = make_angers_dir(tmp_path, {"a1": "400,0.1,0.2\n"}, "1,-999,a1,FALSE\n")
    write_angers(root / "spectra" / "a1.csvy", "400,0.1,0.2\n", leaf="b7")
    with raises_at(root / "spectra" / "a1.csvy", None, "columns name leaf 'b7', not 'a1'"):
        read_angers(root)


def test_read_angers_bad_leaf_file_fails_whole_read(tmp_path):
    leaves = {"a1": "400,0.1,0.2\n", "a2": "400,0.1,0.2\n401,0.1,x\n"}
    root = make_angers_dir(tmp_path, leaves, "1,-999,a1,FALSE\n2,-999,a2,FALSE\n")
    with raises_at(root / "spectra" / "a2.csvy", 13, "non-numeric value 'x'"):
        read_angers(root)


def test_read_angers_empty_spectra_folder(tmp_path):
    root = make_angers_dir(tmp_path, {}, "1,-999,a1,FALSE\n")
    with raises_at(root / "spectra", None, "no *.csvy spectra files"):
        read_angers(root)


# --- property tests ------------------------------------------------------------------

unit = st.floats(min_value=0.0, max_value=1.0)
valid_spectra = st.integers(min_value=1, max_value=40).flatmap(
    lambda n: st.tuples(
        st.lists(st.floats(min_value=1e-3, max_value=1e6), min_size=n, max_size=n, unique=True),
        st.lists(st.tuples(unit, unit), min_size=n, max_size=n),
    )
)
property_settings = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def unpack(example):
    """(wavelengths, [(r, s)]) -> sorted wl, r, and t = s * (1 - r) so that R + T <= 1."""
    wl, pairs = example
    r = np.array([p[0] for p in pairs])
    t = np.array([p[1] for p in pairs]) * (1.0 - r)
    return np.sort(wl), r, t


@property_settings
@given(example=valid_spectra, order=st.permutations(COLUMNS))
def test_csv_round_trip(tmp_path, example, order):
    wl, r, t = unpack(example)
    s = read_spectra(write_csv(tmp_path / "rt.csv", wl, r, t, order))
    np.testing.assert_array_equal(s.wavelength_nm, wl)
    np.testing.assert_array_equal(s.reflectance, r)
    np.testing.assert_array_equal(s.transmittance, t)


@property_settings
@given(example=valid_spectra)
def test_toml_round_trip(tmp_path, example):
    wl, r, t = unpack(example)
    s = read_spectra(write_toml(tmp_path / "rt.toml", wl, r, t))
    np.testing.assert_array_equal(s.wavelength_nm, wl)
    np.testing.assert_array_equal(s.reflectance, r)
    np.testing.assert_array_equal(s.transmittance, t)


csv_like = st.text(alphabet="0123456789.,-+eE naif\r\n#:[]{}=\"'wlrtvgh_", max_size=300)
garbage = st.one_of(
    st.binary(max_size=300),
    csv_like.map(str.encode),
    csv_like.map(lambda text: ("wavelength_nm,reflectance,transmittance\n" + text).encode()),
    csv_like.map(lambda text: ("wlrt = [" + text).encode()),
    csv_like.map(lambda text: (ANGERS_HEADER + "wavelengths,a.001,a.002\n" + text).encode()),
    csv_like.map(lambda text: (METADATA_HEADER + text).encode()),
)


@property_settings
@given(data=garbage, suffix=st.sampled_from([".csv", ".csvy", ".toml"]))
def test_garbage_raises_only_spectra_error(tmp_path, data, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(data)
    try:
        s = read_spectra(path)
    except SpectraError as exc:
        assert str(exc).startswith(f"{path}")
    else:
        n = len(s.wavelength_nm)
        assert n >= 1 and len(s.reflectance) == len(s.transmittance) == n
        assert np.all(np.diff(s.wavelength_nm) > 0) and np.all(s.wavelength_nm > 0)
    try:
        read_angers_metadata(path)
    except SpectraError as exc:
        assert str(exc).startswith(f"{path}")


# --- the real ANGERS data -------------------------------------------------------------


@pytest.fixture(scope="module")
def angers():
    """All ANGERS leaves, read once, and the time that took [s]."""
    start = time.perf_counter()
    leaves = read_angers(ANGERS_DIR)
    return leaves, time.perf_counter() - start


@needs_angers
def test_angers_all_leaves_read(angers):
    leaves, seconds = angers
    files = sorted(p.stem for p in (ANGERS_DIR / "spectra").glob("*.csvy"))
    assert len(leaves) == 226
    assert [s.sample_id for s in leaves] == files
    for s in leaves:
        assert s.wavelength_nm.shape == s.reflectance.shape == s.transmittance.shape == (2051,)
        np.testing.assert_array_equal(s.wavelength_nm, np.arange(400, 2451))
    assert seconds < 30, f"reading ANGERS took {seconds:.1f} s"


@needs_angers
def test_angers_metadata_attached(angers):
    leaves, _ = angers
    leaf = next(s for s in leaves if s.sample_id == "an03r0001")
    # By hand from metadata.csvy: 1.31,9.53,3.01,12.54,4.33,-999,0.0122,0.0055,an03r0001,ACPS,...
    assert leaf.metadata["leaf_chltot_per_area"] == 12.54
    assert leaf.metadata["leaf_chla_per_area"] == 9.53
    assert leaf.metadata["leaf_anth_per_area"] is None
    assert leaf.metadata["scientific_name"] == "Acer pseudoplatanus L."
    assert leaf.metadata["is_experiment"] is False
    assert all(s.metadata["observation_id"] == s.sample_id for s in leaves)


@needs_angers
def test_angers_r_plus_t_matches_documented_maximum(angers):
    leaves, _ = angers
    total = np.array([np.nanmax(s.reflectance + s.transmittance) for s in leaves])
    assert math.isclose(total.max(), 0.9779)  # the number quoted at R_PLUS_T_TOLERANCE
    assert leaves[int(total.argmax())].sample_id == "an03r0232"
    assert total.max() <= 1 + R_PLUS_T_TOLERANCE


@needs_angers
def test_angers_missing_cells(angers):
    leaves, _ = angers
    missing = {
        s.sample_id: int(np.isnan(s.reflectance).sum() + np.isnan(s.transmittance).sum())
        for s in leaves
    }
    assert sum(missing.values()) == 124
    assert sum(n > 0 for n in missing.values()) == 24
    assert missing["an03r0171"] == 23


@needs_angers
def test_angers_single_file_and_ids_filter(angers):
    leaves, _ = angers
    path = ANGERS_DIR / "spectra" / "an03r0232.csvy"
    single = read_spectra(path)
    (filtered,) = read_angers(ANGERS_DIR, ids=["an03r0232"])
    assert single.metadata == {} and filtered.metadata["leaf_chltot_per_area"] == 54.32
    np.testing.assert_array_equal(single.reflectance, filtered.reflectance)
    np.testing.assert_array_equal(single.transmittance, filtered.transmittance)
