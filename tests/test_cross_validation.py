"""Cross-renderer acceptance on the fast grid: POV-Ray multiple scattering against
adding-doubling (hemispherical detector) and Blender Cycles (nadir detector).

The full grid (48 slabs: albedo 0.3-0.999, tau 0.1-20, g 0-0.9) runs in its own
tox environment, ``tox -e crossval``, and writes results/crossval/.
"""

from __future__ import annotations

import numpy as np
import pytest

from harness.render.cache import RenderCache
from harness.validate.cross_validation import AD_TOLERANCE, cross_validate, crossval_grid
from harness.validate.faces_cross_validation import POV_TOLERANCE, cross_validate_faces, faces_grid

pytestmark = [pytest.mark.slow, pytest.mark.requires_povray, pytest.mark.requires_bpy]


@pytest.fixture(scope="module")
def fast_grid(tmp_path_factory):
    cache = RenderCache(tmp_path_factory.mktemp("crossval-cache"))
    return cross_validate(crossval_grid(fast=True), cache=cache, cycles_samples=65536)


def test_multiple_scattering_agrees_with_adding_doubling_hemispherically(fast_grid):
    assert np.abs(fast_grid.ad_error).max() <= AD_TOLERANCE


def test_multiple_scattering_agrees_with_cycles_at_nadir(fast_grid):
    assert (fast_grid.cycles_error_ratio <= 1).all(), fast_grid.cycles_error_ratio


def test_multiple_scattering_agrees_with_nadir_adding_doubling_where_it_converges(fast_grid):
    v = fast_grid.values
    converged = np.isfinite(v["R_ad_nadir"])
    assert converged.sum() >= 4
    for q in "RT":
        assert np.abs(v[f"{q}_pov_multiple"] - v[f"{q}_ad_nadir"])[converged].max() <= AD_TOLERANCE


def test_single_scattering_alone_misses_what_cycles_sees(fast_grid):
    """The deficit multiple scattering is there to fill: at albedo 0.99 and tau 2 single scattering is far off."""
    v = fast_grid.values
    bright = (v["albedo"] == 0.99) & (v["tau"] == 2.0) & (v["g"] == 0.0)
    assert v["R_cycles"][bright] > 2 * v["R_pov_single"][bright]
    assert (v["R_cycles"][bright] - v["R_pov_single"][bright]) > 10 * (3 * v["R_cycles_se"][bright] + 0.005)


def test_orders_converged_with_small_truncation(fast_grid):
    v = fast_grid.values
    assert (v["truncation"] < 2e-4).all()
    assert (v["orders"] < 80).all()


def test_faces_agree_across_povray_cycles_and_exact_solutions(tmp_path):
    """The fast faces grid: two slabs (n 1.33 and 1.45) and two equal layers at n 1.45, POV-Ray's
    faces as geometry and Cycles' Glass BSDF against iadpython's Fresnel boundaries; the report
    states both."""
    from harness.render.multiple_scattering import OrdersQuality
    from harness.report.crossval import faces_summary

    cv = cross_validate_faces(faces_grid(fast=True), cache=RenderCache(tmp_path), cycles_samples=65536)
    assert cv.exact.all() and np.abs(cv.pov_error).max() <= POV_TOLERANCE
    assert (cv.cycles_error_ratio <= 1).all() and cv.passed
    assert cv.values["n"].tolist() == [1.33, 1.45, 1.45] and cv.values["layers"].tolist() == [1, 1, 2]
    assert cv.cycles_samples == 65536
    assert cv.within_cycles_budget.all()
    summary = faces_summary(cv, OrdersQuality())
    assert "| POV-Ray vs exact, R, T (3 leaves) | abs <= 0.005 |" in summary and "FAIL" not in summary
    assert "| Cycles vs exact, its measured budget (tests/test_cycles.py) | <= 4 SE + 0.001 | 6 of 6 values" in summary
    # the run folder: the table holds every answer, the manifest how to rerun it
    import csv
    import json

    from harness.report.crossval import write_faces_crossval

    folder = tmp_path / "run"
    folder.mkdir()
    outputs = write_faces_crossval(folder, cv, OrdersQuality(), ["crossval", "--faces", "--fast"])
    assert sorted(outputs) == sorted(p.name for p in folder.iterdir())
    rows = list(csv.DictReader((folder / "crossval_faces.csv").open()))
    np.testing.assert_allclose([float(r["R_pov"]) for r in rows], cv.values["R_pov"], rtol=1e-8)  # 10 significant digits
    assert [float(r["layers"]) for r in rows] == [1.0, 1.0, 2.0]
    assert json.loads((folder / "manifest.json").read_text())["rerun"] == "python -m harness crossval --faces --fast"
