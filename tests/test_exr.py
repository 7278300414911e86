"""The one EXR reader (harness.io.exr) and Cycles' checks on top of it, on files written here."""

from __future__ import annotations

import numpy as np
import OpenEXR
import pytest

from harness.io.exr import read_exr_rgb
from harness.render.cycles import CyclesError, _read_float_exr

HEADER = {"compression": OpenEXR.NO_COMPRESSION, "type": OpenEXR.scanlineimage}


def _write(path, channels):
    # a fresh header each time: OpenEXR.File fills in the data window of the dict it is given
    with OpenEXR.File(dict(HEADER), {k: np.ascontiguousarray(v) for k, v in channels.items()}) as exr:
        exr.write(str(path))
    return path


def _grey(side, dtype, value=0.3):
    return np.full((side, side, 3), value, dtype=dtype)


@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_rgb_pixels_come_back_exactly_as_float64(tmp_path, dtype):
    pixels = (np.arange(2 * 3 * 3).reshape(2, 3, 3) / 7.0).astype(dtype)
    for name, channels in (("rgb", {"RGB": pixels}),
                           ("separate", {c: pixels[..., k] for k, c in enumerate("RGB")})):
        got = read_exr_rgb(_write(tmp_path / f"{name}.exr", channels))
        assert got.dtype == np.float64 and got.shape == (2, 3, 3)
        np.testing.assert_array_equal(got, pixels.astype(np.float64))
    assert read_exr_rgb(tmp_path / "rgb.exr", pixel_type=dtype).shape == (2, 3, 3)


def test_stored_type_and_channels_are_checked(tmp_path):
    half = _write(tmp_path / "half.exr", {"RGB": _grey(4, np.float16)})
    with pytest.raises(ValueError, match="float16 pixels, expected float32"):
        read_exr_rgb(half, pixel_type=np.float32)
    grey = _write(tmp_path / "grey.exr", {"Y": np.zeros((4, 4), np.float32)})
    with pytest.raises(ValueError, match="expected R, G, B"):
        read_exr_rgb(grey)


def test_cycles_reads_one_grey_32_bit_value_per_pixel(tmp_path):
    pixels = _grey(4, np.float32)
    pixels[1, 2] = 0.7
    got = _read_float_exr(_write(tmp_path / "ok.exr", {"RGB": pixels}), 4)
    assert got.dtype == np.float64 and got.shape == (4, 4)
    np.testing.assert_array_equal(got, pixels[..., 1])


@pytest.mark.parametrize("case, match", [
    ("half", "float16 pixels"),
    ("side", "shape"),
    ("nan", "non-finite"),
    ("colour", "differ in a grey scene"),
])
def test_cycles_refuses_images_it_did_not_ask_for(tmp_path, case, match):
    pixels = _grey(4, np.float16 if case == "half" else np.float32)
    if case == "nan":
        pixels[0, 0] = np.nan
    if case == "colour":
        pixels[0, 0, 2] = 0.5
    path = _write(tmp_path / f"{case}.exr", {"RGB": pixels})
    with pytest.raises(CyclesError, match=match):
        _read_float_exr(path, 5 if case == "side" else 4)
