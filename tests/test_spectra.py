"""Tests for harness.io.spectra: readers for spectra_db csvy (ANGERS, LOPEX), plain tables and HyperBlend TOML."""

from __future__ import annotations

import math
import re
import statistics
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


def write_csv(path: Path, wl, r, t, order=COLUMNS, sep=",") -> Path:
    """Write a plain spectra table with columns in ``order`` (exact float repr), fields joined by ``sep``."""
    columns = {"wavelength_nm": wl, "reflectance": r, "transmittance": t}
    rows = [sep.join(order)]
    rows += [sep.join(repr(float(columns[name][i])) for name in order) for i in range(len(wl))]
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


def assert_good_rows(s: Spectra) -> None:
    """``s`` holds exactly the two rows of :data:`GOOD_CSV`."""
    np.testing.assert_array_equal(s.wavelength_nm, [400, 401])
    np.testing.assert_array_equal(s.reflectance, [0.05, 0.06])
    np.testing.assert_array_equal(s.transmittance, [0.01, 0.02])


# --- reading valid files --------------------------------------------------------


def test_plain_csv(tmp_path):
    path = tmp_path / "leaf7.csv"
    path.write_text(GOOD_CSV)
    s = read_spectra(path)
    assert isinstance(s, Spectra)
    assert_good_rows(s)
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
    assert_good_rows(s)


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
    # one replicate of each: no spread
    assert (s.n_reflectance, s.n_transmittance) == (1, 1)
    assert s.reflectance_std is s.transmittance_std is s.reflectance_sem is s.transmittance_sem is None


def test_r_plus_t_within_tolerance_is_accepted(tmp_path):
    path = tmp_path / "x.csv"
    t = 0.5 + R_PLUS_T_TOLERANCE / 2
    path.write_text(f"wavelength_nm,reflectance,transmittance\n800,0.5,{t}\n")
    assert read_spectra(path).reflectance[0] == 0.5


# --- one test per bad input ---------------------------------------------------------


# Small bad files, each refused with the file and line named: (file name, text,
# 1-based line or None where no one line is at fault, message fragment).
BAD_FILES = [
    pytest.param('x.xlsx', GOOD_CSV, None, "unknown spectra format '.xlsx'", id='unknown_suffix'),
    pytest.param('x.csv', "wavelength_nm,reflectance,transmittance\n\n", 1, "no data rows", id='csv_header_without_rows'),
    pytest.param('x.csvy', ANGERS_HEADER, None, "no column header", id='csvy_yaml_header_only'),
    pytest.param('x.toml', "\nwlrt = []\n", 2, "non-empty array", id='toml_empty_array'),
    pytest.param('x.csv', "wavelength_nm,reflectance,reflectance,transmittance\n400,0.1,0.1,0.1\n", 1, "2 columns named 'reflectance'", id='csv_duplicate_column'),
    pytest.param('x.csvy', ANGERS_HEADER + "wavelengths,an03r9999.001\n400,0.1\n", 11, "missing column 'an03r9999.002'", id='csvy_missing_transmittance_column'),
    pytest.param('x.csvy', ANGERS_HEADER + "wavelengths,an03r9999.002\n400,0.1\n", 11, "numbered .001, .002, ... in file order: replicate 1 is 'an03r9999.002'", id='csvy_missing_reflectance_column'),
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


def test_a_file_in_micrometres_or_percent_is_refused_with_the_hint(tmp_path):
    um = tmp_path / "um.csv"
    um.write_text("wavelength,R,T\n0.4,0.05,0.01\n0.401,0.06,0.02\n")
    with raises_at(um, 2, "if the file is in micrometres, multiply them by 1000"):
        read_spectra(um, wavelength_range_nm=(400.0, 2500.0))
    assert read_spectra(um).wavelength_nm[0] == 0.4  # a reader with no range reads any positive wavelength
    percent = tmp_path / "percent.csv"  # in percent, with noise below zero near 400 nm
    percent.write_text("wavelength,R,T\n400,5.1,-0.09\n401,5.2,0.1\n")
    with raises_at(percent, 2, "if the file is in percent (largest value 5.2)"):
        read_spectra(percent)


def test_small_negative_readings_are_noise_and_kept(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text(GOOD_CSV + "402,0.1,-0.0004\n403,-0.005,0.2\n")
    spectra = read_spectra(path)
    assert spectra.transmittance[-2] == -0.0004 and spectra.reflectance[-1] == -0.005


@pytest.mark.parametrize(
    ("row", "problem"),
    [
        ("402,-0.01,0.1", "negative reflectance -0.01 at 402 nm"),
        ("402,0.1,-0.006", "negative transmittance -0.006 at 402 nm (below -0.005: more than noise)"),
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


def test_csvy_spectra_types_order_is_the_column_order(tmp_path):
    header = ANGERS_HEADER.replace("#- R\n#- T", "#- T\n#- R")
    path = write_angers(tmp_path / "x.csvy", "400,0.2,0.3\n", header=header)
    s = read_spectra(path)
    assert (s.reflectance[0], s.transmittance[0]) == (0.3, 0.2)  # .001 is T, .002 is R


# --- spectra_db csvy with replicate columns ---------------------------------------------


def replicate_header(types=None) -> str:
    """A spectra_db YAML header; ``types``: list -> block list, str -> scalar, None -> no key."""
    if types is None:
        body = ""
    elif isinstance(types, str):
        body = f"#spectra_types: {types}\n"
    else:
        body = "#spectra_types:\n" + "".join(f"#- {t}\n" for t in types)
    return f"#---\n{body}#resources: {{}}\n#---\n"


def write_replicates(path: Path, table, types=None, leaf="leaf_01") -> Path:
    """Write a csvy file: ``table`` rows = [wavelength, replicate 1, replicate 2, ...]."""
    k = len(table[0]) - 1
    names = ",".join(f"{leaf}.{j:03d}" for j in range(1, k + 1))
    rows = "".join(",".join("" if v is None else repr(v) for v in row) + "\n" for row in table)
    path.write_text(replicate_header(types) + f"wavelengths,{names}\n" + rows)
    return path


# The first three rows of LOPEX leaf lopex_01 (EcoSIS spectra_db compilation):
# five R, T pairs, alternating.
LOPEX_ROWS = """\
400,0.0375,0.0052,0.0374,0.0024,0.0371,0.0035,0.0359,0.0036,0.0364,0.0084
401,0.0377,0.0057,0.0373,0.0027,0.0369,0.0038,0.0358,0.0039,0.0361,0.0091
402,0.0373,0.0065,0.0375,0.0031,0.0372,0.0042,0.0362,0.0044,0.0362,0.0097
"""


def test_lopex_style_alternating_replicates(tmp_path):
    names = ",".join(f"lopex_01.{j:03d}" for j in range(1, 11))
    path = tmp_path / "lopex_01.csvy"
    path.write_text(replicate_header(["R", "T"] * 5) + f"wavelengths,{names}\n" + LOPEX_ROWS)
    s = read_spectra(path)
    assert s.sample_id == "lopex_01"
    assert (s.n_reflectance, s.n_transmittance) == (5, 5)
    # by hand at 400 nm: R = (0.0375 + 0.0374 + 0.0371 + 0.0359 + 0.0364) / 5
    assert math.isclose(s.reflectance[0], 0.03686, rel_tol=1e-12)
    assert math.isclose(s.transmittance[0], 0.00462, rel_tol=1e-12)
    t400 = [0.0052, 0.0024, 0.0035, 0.0036, 0.0084]
    assert math.isclose(s.transmittance_std[0], statistics.stdev(t400), rel_tol=1e-12)
    assert math.isclose(s.transmittance_sem[0], statistics.stdev(t400) / math.sqrt(5), rel_tol=1e-12)
    table = np.array([[float(v) for v in line.split(",")] for line in LOPEX_ROWS.splitlines()])
    np.testing.assert_allclose(s.reflectance, table[:, 1::2].mean(axis=1), rtol=1e-14)
    np.testing.assert_allclose(s.reflectance_std, table[:, 1::2].std(axis=1, ddof=1), rtol=1e-12)
    np.testing.assert_allclose(s.transmittance_sem, table[:, 2::2].std(axis=1, ddof=1) / math.sqrt(5),
                               rtol=1e-12)
    for array in (s.reflectance, s.reflectance_std, s.transmittance_sem):
        assert array.dtype == np.float64 and array.shape == (3,) and not array.flags.writeable


@pytest.mark.parametrize(
    ("types", "r_columns", "t_columns"),
    [
        pytest.param(None, [1, 3], [2, 4], id="absent_alternates"),
        pytest.param(".na.character", [1, 3], [2, 4], id="R_NA_alternates"),
        pytest.param("", [1, 3], [2, 4], id="empty_alternates"),
        pytest.param(["R", "R", "R", "T"], [1, 2, 3], [4], id="grouped_unequal_counts"),
        pytest.param(["T", "R", "T", "T"], [2], [1, 3, 4], id="any_order"),
    ],
)
def test_spectra_types_choose_the_columns(tmp_path, types, r_columns, t_columns):
    table = [[400, 0.11, 0.21, 0.12, 0.22], [401, 0.13, 0.23, 0.14, 0.26]]
    s = read_spectra(write_replicates(tmp_path / "x.csvy", table, types))
    values = np.array(table)
    np.testing.assert_allclose(s.reflectance, values[:, r_columns].mean(axis=1), rtol=1e-14)
    np.testing.assert_allclose(s.transmittance, values[:, t_columns].mean(axis=1), rtol=1e-14)
    assert (s.n_reflectance, s.n_transmittance) == (len(r_columns), len(t_columns))
    assert (s.reflectance_std is None) == (len(r_columns) == 1)
    assert (s.transmittance_sem is None) == (len(t_columns) == 1)


def test_replicates_with_empty_cells(tmp_path):
    # 400 nm: R replicates 0.1, (empty), 0.3; 401 nm: only one R filled; 402 nm: no R at all
    table = [[400, 0.1, 0.2, None, 0.2, 0.3, 0.2], [401, None, 0.2, 0.5, 0.2, None, 0.2],
             [402, None, 0.2, None, 0.2, None, 0.2]]
    s = read_spectra(write_replicates(tmp_path / "x.csvy", table))
    assert math.isclose(s.reflectance[0], 0.2, rel_tol=1e-14)
    assert math.isclose(s.reflectance_std[0], statistics.stdev([0.1, 0.3]), rel_tol=1e-12)
    assert math.isclose(s.reflectance_sem[0], statistics.stdev([0.1, 0.3]) / math.sqrt(2), rel_tol=1e-12)
    assert s.reflectance[1] == 0.5 and math.isnan(s.reflectance_std[1]) and math.isnan(s.reflectance_sem[1])
    assert math.isnan(s.reflectance[2]) and math.isnan(s.reflectance_std[2])
    np.testing.assert_allclose(s.transmittance_std, [0.0, 0.0, 0.0], atol=1e-16)  # three equal 0.2: rounding only


def test_replicate_r_plus_t_is_checked_on_the_means(tmp_path):
    # one replicate pair sums to 1.1, the means to 0.9: accepted
    table = [[400, 0.6, 0.5, 0.2, 0.5]]
    assert math.isclose(read_spectra(write_replicates(tmp_path / "x.csvy", table)).reflectance[0], 0.4)
    path = write_replicates(tmp_path / "y.csvy", [[400, 0.6, 0.5, 0.5, 0.5]])
    with raises_at(path, 5, "R + T = 1.05 above 1 + 0.01 at 400 nm"):
        read_spectra(path)


# Bad replicate files: (types, header names after 'wavelengths', rows, line, message).
BAD_REPLICATES = [
    pytest.param(None, "a.001,a.002,a.003", "400,0.1,0.1,0.1\n", 4, "no spectra_types and 3 replicate columns", id="odd_without_types"),
    pytest.param(["R", "PA"], "a.001,a.002", "400,0.1,0.1\n", 2, "spectra_types entry 2 is 'PA' (pseudo-absorbance", id="PA_entry"),
    pytest.param("CRR", "a.001", "400,0.1\n", 2, "spectra_types entry 1 is 'CRR' (continuum-removed", id="scalar_CRR"),
    pytest.param(["R", "t"], "a.001,a.002", "400,0.1,0.1\n", 2, "spectra_types entry 2 is 't'", id="lower_case_entry"),
    pytest.param(["R", "[T]"], "a.001,a.002", "400,0.1,0.1\n", 2, "spectra_types entry 2 is ['T']", id="nested_list_entry"),
    pytest.param("R", "a.001,a.002", "400,0.1,0.1\n", 2, "no transmittance column: spectra_types has no T entry", id="reflectance_only"),
    pytest.param(["T", "T"], "a.001,a.002", "400,0.1,0.1\n", 2, "no reflectance column", id="transmittance_only"),
    pytest.param("{R: 1}", "a.001,a.002", "400,0.1,0.1\n", 2, "spectra_types must be R, T or a list", id="mapping"),
    pytest.param(["R", "T", "R"], "a.001,a.002", "400,0.1,0.1\n", 8, "missing column 'a.003' (spectra_types lists 3", id="types_longer"),
    pytest.param(["R", "T"], "a.001,a.002,a.003", "400,0.1,0.1,0.1\n", 7, "replicate column 'a.003' has no spectra_types entry", id="types_shorter"),
    pytest.param(None, "a.001,a.002,a.003,a.004", "400,0.1,0.1,,0.1\n401,0.1,0.1,,0.1\n", 4, "replicate column 'a.003' (R) is empty in every row", id="empty_replicate_column"),
    pytest.param(None, "a.001,notes", "400,0.1,x\n", 4, "column 'notes' is neither 'wavelengths' nor a replicate", id="stray_column"),
    pytest.param(None, "a.001,a.003", "400,0.1,0.1\n", 4, "replicate 2 is 'a.003'", id="numbering_gap"),
    pytest.param(None, "a.001,b.002", "400,0.1,0.1\n", 4, "replicate columns name more than one leaf: ['a', 'b']", id="two_leaves"),
    pytest.param(None, "", "400\n", 4, "no replicate columns", id="no_replicates"),
    pytest.param(None, "a.001,a.002,a.003,a.004", "400,0.1,0.1,-0.01,0.1\n", 5, "column 'a.003': negative reflectance -0.01 at 400 nm", id="negative_replicate"),
    pytest.param(None, "a.001,a.002,a.003,a.004", "400,0.1,0.1,0.1,1.5\n", 5, "column 'a.004': transmittance 1.5 above 1 at 400 nm", id="replicate_above_one"),
]


@pytest.mark.parametrize("types, names, rows, line, message", BAD_REPLICATES)
def test_bad_replicate_file(tmp_path, types, names, rows, line, message):
    path = tmp_path / "x.csvy"
    path.write_text(replicate_header(types) + "wavelengths" + ("," + names if names else "") + "\n" + rows)
    with raises_at(path, line, message):
        read_spectra(path)


valid_replicates = st.tuples(st.integers(1, 4), st.integers(1, 4), st.integers(1, 12)).flatmap(
    lambda shape: st.tuples(
        st.permutations(["R"] * shape[0] + ["T"] * shape[1]),
        st.lists(st.lists(st.floats(0.0, 0.5), min_size=sum(shape[:2]), max_size=sum(shape[:2])),
                 min_size=shape[2], max_size=shape[2]),
    )
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(example=valid_replicates)
def test_replicate_statistics_match_numpy(tmp_path, example):
    types, values = example
    values = np.array(values)
    table = [[400.0 + i, *row] for i, row in enumerate(values.tolist())]
    s = read_spectra(write_replicates(tmp_path / "p.csvy", table, list(types)))
    for kind, mean, std, sem, n in (("R", s.reflectance, s.reflectance_std, s.reflectance_sem, s.n_reflectance),
                                    ("T", s.transmittance, s.transmittance_std, s.transmittance_sem,
                                     s.n_transmittance)):
        chosen = values[:, [j for j, t in enumerate(types) if t == kind]]
        assert n == chosen.shape[1]
        np.testing.assert_allclose(mean, chosen.mean(axis=1), rtol=1e-12, atol=1e-15)
        if n == 1:
            assert std is None and sem is None
        else:
            np.testing.assert_allclose(std, chosen.std(axis=1, ddof=1), rtol=1e-9, atol=1e-15)
            np.testing.assert_allclose(sem, chosen.std(axis=1, ddof=1) / math.sqrt(n), rtol=1e-9, atol=1e-15)


# --- plain tables: header spellings, columns=, whitespace, percent -------------------------


@pytest.mark.parametrize(
    "header",
    ["Wavelength,R,T", "WL,Refl,Trans", "lambda,rho,tau", "NM,Reflectance,Transmittance",
     "wavelength_nm,r,t", " Wavelength_NM , REFL , TAU "],
)
def test_header_spellings(tmp_path, header):
    path = tmp_path / "x.csv"
    path.write_text(f"{header}\n400,0.05,0.01\n401,0.06,0.02\n")
    s = read_spectra(path)
    assert_good_rows(s)


def test_columns_mapping(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("Tleaf,Wave,R,Rleaf\n0.01,400,0.9,0.05\n0.02,401,0.9,0.06\n")
    mapping = {"wavelength_nm": "Wave", "reflectance": "rleaf", "transmittance": "Tleaf"}
    s = read_spectra(path, columns=mapping)  # header names match case-insensitively
    np.testing.assert_array_equal(s.reflectance, [0.05, 0.06])
    np.testing.assert_array_equal(s.transmittance, [0.01, 0.02])
    partial = read_spectra(path, columns={"wavelength_nm": "Wave", "transmittance": "Tleaf"})
    np.testing.assert_array_equal(partial.reflectance, [0.9, 0.9])  # 'R' found by its alias


def test_columns_mapping_can_take_an_alias_from_another_role(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("wl,T,trans\n400,0.05,0.01\n")  # here 'T' is mislabelled reflectance
    s = read_spectra(path, columns={"reflectance": "T"})  # so transmittance is the other alias, 'trans'
    assert (s.reflectance[0], s.transmittance[0]) == (0.05, 0.01)


@pytest.mark.parametrize(
    ("text", "columns", "line", "problem"),
    [
        ("R,reflectance,wl,T\n0.1,0.1,400,0.1\n", None, 1, "2 columns named 'reflectance' (R, reflectance): choose one with columns="),
        ("wl,R,T\n400,0.1,0.1\n", {"reflectance": "Rleaf"}, 1, "missing column 'Rleaf' (columns={'reflectance': 'Rleaf'}"),
        ("wl,R,T\n400,0.1,0.1\n", {"reflectance": "R", "transmittance": "r"}, 1, "column 'R' is given as both reflectance and transmittance"),
        ("wl,R\n400,0.1\n", {"reflectance": "R"}, 1, "missing column 'transmittance' (a header named any of t, transmittance, trans, tau"),
        ("400,0.1,0.1\n", {"reflectance": "R"}, 1, "columns= names header columns, but the first row is numbers"),
    ],
)
def test_bad_columns(tmp_path, text, columns, line, problem):
    path = tmp_path / "x.csv"
    path.write_text(text)
    with raises_at(path, line, problem):
        read_spectra(path, columns=columns)


@pytest.mark.parametrize(
    ("columns", "problem"),
    [
        ({"R": "Rleaf"}, "unknown role(s) ['R']"),
        ({"reflectance": ""}, "must be a non-empty string"),
        ({"reflectance": 3}, "must be a non-empty string"),
        (["Wave", "R", "T"], "must be a mapping"),
    ],
)
def test_unusable_columns_argument_is_a_value_error(tmp_path, columns, problem):
    path = tmp_path / "x.csv"
    path.write_text(GOOD_CSV)
    with pytest.raises(ValueError, match=re.escape(problem)):
        read_spectra(path, columns=columns)


@pytest.mark.parametrize("suffix", [".csvy", ".toml"])
def test_columns_argument_is_for_plain_tables_only(tmp_path, suffix):
    path = tmp_path / f"x{suffix}"
    path.write_text("wlrt = [[400, 0.1, 0.1]]\n")
    with pytest.raises(ValueError, match=re.escape(f"columns= applies to .csv, .txt, .dat files, not {suffix}")):
        read_spectra(path, columns={"reflectance": "R"})


@pytest.mark.parametrize("suffix", [".txt", ".dat", ".TXT"])
def test_whitespace_table_with_header_and_comments(tmp_path, suffix):
    path = tmp_path / f"leaf{suffix}"
    path.write_text("# exported by the spectrometer\n#  2 rows\n\nWavelength\tR   T\n400\t0.05  0.01\n\n"
                    "  401 0.06\t0.02  \n")
    s = read_spectra(path)
    assert_good_rows(s)
    assert s.sample_id == "leaf"


@pytest.mark.parametrize(("name", "text"), [("x.dat", "400 0.05 0.01\n401 6e-2 0.02\n"),
                                            ("x.txt", "400.0\t0.05\t0.01\n401\t0.06\t0.02\n"),
                                            ("x.csv", "400,0.05,0.01\n401,0.06,0.02\n")])
def test_table_without_header_is_wavelength_r_t(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    s = read_spectra(path)
    assert_good_rows(s)


@pytest.mark.parametrize(
    ("name", "text", "line", "problem"),
    [
        ("x.txt", "400 0.05 0.01 7\n", 1, "no header row and 4 columns: a table without a header must have exactly 3"),
        ("x.dat", "400 0.05\n", 1, "no header row and 2 columns"),
        ("x.txt", "400 0.05 0.01\n401 0.06\n", 2, "row has 2 fields, header has 3"),
        ("x.txt", "wl R T\n400 0.05 0,01\n", 2, "column 'T': non-numeric value '0,01'"),
        ("x.txt", "wl R T\n400 0.05 nan\n", 2, "column 'T': non-finite value 'nan'"),
        ("x.txt", "# only a comment\n", None, "no column header and no spectra rows"),
        ("x.txt", "wl R T\n", 1, "no data rows after the column header"),
        ("x.txt", GOOD_CSV, 1, ".txt files are whitespace-separated (save a comma-separated table as .csv)"),
        ("x.dat", "wl R Rho T\n400 0.1 0.1 0.1\n", 1, "2 columns named 'reflectance' (R, Rho)"),
    ],
)
def test_bad_whitespace_table(tmp_path, name, text, line, problem):
    path = tmp_path / name
    path.write_text(text)
    with raises_at(path, line, problem):
        read_spectra(path)


PERCENT = "wavelength_nm,reflectance,transmittance\n400,5.2,1.1\n401,48.5,45.0\n"


def test_percent_is_refused_with_advice(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text(PERCENT)
    with raises_at(path, 2, "reflectance 5.2 above 1 at 400 nm; if the file is in percent (largest value 48.5), "
                   "divide by 100 or read it with scale=0.01"):
        read_spectra(path)


def test_value_above_100_gets_no_percent_advice(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("wl,R,T\n400,0.1,0.1\n401,150,0.1\n")
    with pytest.raises(SpectraError, match=r"reflectance 150 above 1 at 401 nm$"):
        read_spectra(path)


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("x.csv", PERCENT),
        ("x.txt", PERCENT.replace(",", " ")),
        ("x.toml", "wlrt = [[400, 5.2, 1.1], [401, 48.5, 45.0]]\n"),
        ("x.csvy", replicate_header() + "wavelengths,a.001,a.002\n400,5.2,1.1\n401,48.5,45.0\n"),
    ],
)
def test_scale_reads_percent(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    s = read_spectra(path, scale=0.01)
    np.testing.assert_allclose(s.reflectance, [0.052, 0.485], rtol=1e-15)
    np.testing.assert_allclose(s.transmittance, [0.011, 0.45], rtol=1e-15)
    np.testing.assert_array_equal(s.wavelength_nm, [400, 401])  # wavelengths are not scaled


def test_scale_applies_before_the_checks(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("wl,R,T\n400,60,45\n")  # 0.6 + 0.45 > 1 + tolerance once scaled
    with raises_at(path, 2, "R + T = 1.05 above 1 + 0.01 at 400 nm"):
        read_spectra(path, scale=0.01)


@pytest.mark.parametrize("scale", [0, -0.01, float("nan"), float("inf"), "x", [0.01]])
def test_unusable_scale_is_a_value_error(tmp_path, scale):
    path = tmp_path / "x.csv"
    path.write_text(GOOD_CSV)
    with pytest.raises(ValueError, match="scale must be"):
        read_spectra(path, scale=scale)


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


def test_read_angers_metadata_empty_cells_are_none(tmp_path):
    path = tmp_path / "metadata.csvy"
    path.write_text(METADATA_HEADER + ",,a1,\n 7 ,  ,a2,TRUE\n")
    table = read_angers_metadata(path)
    assert table["a1"] == {"leaf_chltot_per_area": None, "leaf_anth_per_area": None, "observation_id": "a1",
                           "is_experiment": None}
    assert table["a2"]["leaf_chltot_per_area"] == 7.0 and table["a2"]["leaf_anth_per_area"] is None


def test_read_angers_metadata_empty_string_cell_is_none(tmp_path):
    path = tmp_path / "metadata.csvy"
    path.write_text("#---\n#resources:\n#  fields:\n#  - name: observation_id\n#    type: string\n"
                    "#  - name: species_code\n#    type: string\n#---\nobservation_id,species_code\nx1,\n")
    assert read_angers_metadata(path)["x1"]["species_code"] is None


def test_read_angers_metadata_empty_observation_id(tmp_path):
    path = tmp_path / "metadata.csvy"
    path.write_text(METADATA_HEADER + "1,2,a1,FALSE\n1,2,,FALSE\n")
    with raises_at(path, 15, "empty observation_id"):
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
@given(example=valid_spectra, order=st.permutations(COLUMNS), sep=st.sampled_from([" ", "\t", "  \t "]))
def test_whitespace_table_round_trip(tmp_path, example, order, sep):
    wl, r, t = unpack(example)
    s = read_spectra(write_csv(tmp_path / "rt.txt", wl, r, t, order, sep))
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
    csv_like.map(lambda text: ("#---\n#spectra_types: " + text.replace("\n", "\n#") + "\n#---\n"
                               "wavelengths,a.001,a.002,a.003,a.004\n400,0.1,0.1,0.2,0.2\n").encode()),
)


@property_settings
@given(data=garbage, suffix=st.sampled_from([".csv", ".csvy", ".toml", ".txt"]))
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
def angers(angers_dir):
    """All ANGERS leaves, read once, and the time that took [s]."""
    start = time.perf_counter()
    leaves = read_angers(angers_dir)
    return leaves, time.perf_counter() - start


@pytest.mark.requires_angers
def test_angers_all_leaves_read(angers, angers_dir):
    leaves, seconds = angers
    files = sorted(p.stem for p in (angers_dir / "spectra").glob("*.csvy"))
    assert len(leaves) == 226
    assert [s.sample_id for s in leaves] == files
    for s in leaves:
        assert s.wavelength_nm.shape == s.reflectance.shape == s.transmittance.shape == (2051,)
        np.testing.assert_array_equal(s.wavelength_nm, np.arange(400, 2451))
        assert (s.n_reflectance, s.n_transmittance) == (1, 1) and s.reflectance_std is None
    assert seconds < 30, f"reading ANGERS took {seconds:.1f} s"


@pytest.mark.requires_angers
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


@pytest.mark.requires_angers
def test_angers_r_plus_t_matches_documented_maximum(angers):
    leaves, _ = angers
    total = np.array([np.nanmax(s.reflectance + s.transmittance) for s in leaves])
    assert math.isclose(total.max(), 0.9779)  # the number quoted at R_PLUS_T_TOLERANCE
    assert leaves[int(total.argmax())].sample_id == "an03r0232"
    assert total.max() <= 1 + R_PLUS_T_TOLERANCE


@pytest.mark.requires_angers
def test_angers_missing_cells(angers):
    leaves, _ = angers
    missing = {
        s.sample_id: int(np.isnan(s.reflectance).sum() + np.isnan(s.transmittance).sum())
        for s in leaves
    }
    assert sum(missing.values()) == 124
    assert sum(n > 0 for n in missing.values()) == 24
    assert missing["an03r0171"] == 23


@pytest.mark.requires_angers
def test_angers_single_file_and_ids_filter(angers, angers_dir):
    leaves, _ = angers
    path = angers_dir / "spectra" / "an03r0232.csvy"
    single = read_spectra(path)
    (filtered,) = read_angers(angers_dir, ids=["an03r0232"])
    assert single.metadata == {} and filtered.metadata["leaf_chltot_per_area"] == 54.32
    np.testing.assert_array_equal(single.reflectance, filtered.reflectance)
    np.testing.assert_array_equal(single.transmittance, filtered.transmittance)
