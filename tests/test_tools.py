"""Shared helpers: the stored arrays of the cache folder."""

import os

import numpy as np
import pytest

from harness.tools import stored_array


def test_an_array_is_computed_once_then_read_back(tmp_path, monkeypatch):
    monkeypatch.setenv("POVLEAF_CACHE", str(tmp_path))
    calls = []

    def compute():
        calls.append(1)
        return np.arange(6.0).reshape(2, 3)

    first = stored_array("things", "a.npy", (2, 3), compute)
    second = stored_array("things", "a.npy", (2, 3), compute)
    assert len(calls) == 1 and np.array_equal(first, second)
    assert [p.name for p in (tmp_path / "things").iterdir()] == ["a.npy"]  # no temporary left behind


@pytest.mark.parametrize("damage", [b"not an array", None])
def test_a_damaged_or_misshapen_file_is_computed_again(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("POVLEAF_CACHE", str(tmp_path))
    path = tmp_path / "things" / "a.npy"
    path.parent.mkdir()
    if damage is None:
        np.save(path, np.zeros((3, 2)))  # another shape
    else:
        path.write_bytes(damage)
    got = stored_array("things", "a.npy", (2, 3), lambda: np.ones((2, 3)))
    np.testing.assert_array_equal(got, np.ones((2, 3)))
    np.testing.assert_array_equal(np.load(path), np.ones((2, 3)))  # and replaced


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_an_unwritable_cache_is_skipped(tmp_path, monkeypatch):
    tmp_path.chmod(0o500)
    monkeypatch.setenv("POVLEAF_CACHE", str(tmp_path / "cache"))
    try:
        np.testing.assert_array_equal(stored_array("t", "a.npy", (1,), lambda: np.ones(1)), np.ones(1))
    finally:
        tmp_path.chmod(0o700)


def test_a_cache_path_that_is_a_file_is_skipped(tmp_path, monkeypatch):
    # works as root too: a folder cannot be made where a file is
    (tmp_path / "cache").write_text("a file")
    monkeypatch.setenv("POVLEAF_CACHE", str(tmp_path / "cache"))
    np.testing.assert_array_equal(stored_array("t", "a.npy", (1,), lambda: np.ones(1)), np.ones(1))
