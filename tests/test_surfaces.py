"""Parameter surfaces: surface functions, the lookup table, the comparison, and the pyvista PNGs.

The surface data here come from the closed-form single-scattering model (the
renderer's oracle), so these tests render no POV-Ray scene and stay fast.
"""

import inspect
import re

import numpy as np
import pytest

from harness.model.hyperblend import HYPERBLEND
from harness.fit.inversion import (
    CONVERGED,
    RenderedGrid,
    closed_form_model,
    invert,
    polynomials_from_fit,
    starting_guess_targets,
)
from harness.fit.surfaces import (
    MethodScore,
    ParameterTable,
    compare_inversions,
    fit_surface_data,
    fit_surface_function,
    fit_surface_functions,
    held_out_targets,
    lattice_targets,
)
from harness.report.surfaces import plot_surface


@pytest.fixture(scope="module")
def surface_setup():
    grid = RenderedGrid.build(HYPERBLEND, model=closed_form_model)
    a, ra, ta = starting_guess_targets()
    guess = polynomials_from_fit(HYPERBLEND, a, invert(ra, ta, HYPERBLEND, model=closed_form_model, start=grid))
    data = fit_surface_data(HYPERBLEND, model=closed_form_model, grid=grid, start=guess, r_step=0.01, t_step=0.04)
    return grid, data, fit_surface_functions(data)


def test_lattice_is_even_and_inside_r_plus_t_le_1():
    grid = RenderedGrid.build(HYPERBLEND, model=closed_form_model)
    r, t = lattice_targets(grid, r_step=0.01, t_step=0.05)
    assert (r + t <= 1 + 1e-12).all() and (r > 0).all() and (t > 0).all()
    assert r.max() <= grid.reflectance.max() + 0.01
    np.testing.assert_allclose(np.unique(np.round(np.diff(np.unique(r)), 9)), [0.01])


@pytest.mark.parametrize(
    "form, coefficients",
    [("exp", (0.3, -4.0, 0.5, -2.0)), ("power", (0.4, 0.5, 0.3, 1.5)), ("log", (0.05, 2.0, -0.1, 2.0))],
)
def test_surface_functions_recover_their_own_forms(form, coefficients):
    rng = np.random.default_rng(1)
    r, t = rng.uniform(0.01, 0.12, 300), rng.uniform(0.02, 0.9, 300)
    from harness.fit.surfaces import _form

    values = _form(form, r, t, coefficients)
    f = fit_surface_function("x", r, t, values, form=form)
    assert f.rmse < 1e-6 * max(1.0, np.ptp(values))
    np.testing.assert_allclose(f(r, t), values, atol=1e-6)


def test_surface_data_and_functions(surface_setup):
    _, data, model = surface_setup
    fit = data.fit  # the whole lattice
    converged = fit.status == CONVERGED
    # The surface data are the converged lattice points, each within invert's tol of its target.
    np.testing.assert_array_equal(data.r, fit.target_reflectance[converged])
    np.testing.assert_array_equal(data.t, fit.target_transmittance[converged])
    tol = inspect.signature(invert).parameters["tol"].default
    assert np.maximum(np.abs(fit.error_r), np.abs(fit.error_t))[converged].max() <= tol
    # Measured: of the 118 lattice points 83 converge from the grid start, 81 from the polynomial
    # start; the other 35 are out of reach (closest point >= 5e-4 away).  Budget: the polynomial
    # start may leave at most 5 of the 83 reachable points unconverged.
    assert fit.status.size == 118 and converged.sum() >= 78
    assert [f.form for f in model.functions] == ["exp", "log", "power", "exp"]
    x = model(data.r, data.t)
    assert x.shape == (data.r.size, 4)
    assert (x >= HYPERBLEND.search_lower).all() and (x <= HYPERBLEND.search_upper).all()


def test_lookup_table_interpolates_its_points_and_starts_the_optimiser(surface_setup, tmp_path):
    _, data, _ = surface_setup
    table = ParameterTable.from_surface_data(data)
    np.testing.assert_allclose(table(data.r, data.t), HYPERBLEND.clip(data.x), atol=1e-9)
    # outside the hull: the nearest point, inside the search box
    far = table([0.5], [0.01])
    assert np.isfinite(far).all() and not table.inside([0.5], [0.01])[0]
    table.save(tmp_path / "table.npz")
    again = ParameterTable.load(tmp_path / "table.npz")
    np.testing.assert_array_equal(again(data.r[:5], data.t[:5]), table(data.r[:5], data.t[:5]))
    fit = invert(data.r[:10] + 0.002, data.t[:10] + 0.005, HYPERBLEND, model=closed_form_model, start=table)
    assert (fit.status == CONVERGED).mean() >= 0.9


def test_inversion_comparison_scores_every_method(surface_setup):
    grid, data, model = surface_setup
    table = ParameterTable.from_surface_data(data)
    r, t = held_out_targets(grid, table, count=40)
    assert r.size == 40 and table.inside(r, t).all()
    comparison = compare_inversions(r, t, HYPERBLEND, model=closed_form_model, grid=grid, surfaces=model, table=table)
    methods = [s.method for s in comparison.scores]
    assert methods == ["optimisation (grid start)", "optimisation (table start)", "surface functions", "lookup table"]
    exact = comparison.score("optimisation (grid start)")
    assert exact.within_tol >= 0.9 and exact.forward_calls > 1
    for fast in ("surface functions", "lookup table"):
        s = comparison.score(fast)
        assert s.forward_calls == 1 and s.evaluations == 40  # one render to check, nothing else
        assert s.rmse_t >= exact.rmse_t  # the fast methods are not more accurate


def test_speedups_divide_the_other_methods_time_by_this_ones():
    def score(parameters_s, total_s):
        return MethodScore("m", 10, 0.0, 0.0, 0.0, 1.0, 0.0, total_s, 10, 1, parameters_s)

    slow, fast = score(2.0, 3.0), score(0.01, 0.5)
    assert fast.speedup(slow) == pytest.approx(200.0) and fast.total_speedup(slow) == pytest.approx(6.0)
    assert slow.speedup(fast) == pytest.approx(0.005)
    instant = score(0.0, 0.0)  # a method too fast for the clock gets a finite ratio, not a division by zero
    assert np.isfinite(instant.speedup(slow)) and np.isfinite(instant.total_speedup(slow))


@pytest.mark.slow  # two renders and HTML exports (trame's server starts on the first): 10-20 s on 2 shared cores
def test_surface_png_has_size_content_and_the_fitted_range(surface_setup, tmp_path):
    pytest.importorskip("pyvista")
    from PIL import Image

    from harness.report.surfaces import check_headless_rendering

    works, message = check_headless_rendering()
    assert works, message

    _, data, model = surface_setup
    function = model.functions[0]  # ad
    info = plot_surface(data, function, tmp_path / "ad.png", html_path=tmp_path / "ad.html", window_size=(640, 480))
    with Image.open(tmp_path / "ad.png") as image:
        assert image.size == (640, 480)
        pixels = np.asarray(image.convert("RGB")).reshape(-1, 3)
    assert len(np.unique(pixels, axis=0)) > 100  # not blank
    assert (pixels.std(axis=0) > 10).all()
    assert (np.abs(pixels.astype(int) - [220, 20, 60]).sum(axis=1) < 60).sum() > 50  # the crimson fitted points
    # what was plotted is exactly the fitted data's range
    ad = data.value("ad")
    assert info["points"] == data.r.size
    np.testing.assert_allclose(info["points_range"], (ad.min(), ad.max()), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(info["r_range"], (data.r.min(), data.r.max()), rtol=1e-6)
    np.testing.assert_allclose(info["t_range"], (data.t.min(), data.t.max()), rtol=1e-6)
    # the HTML view: pyvista's vtk.js export, the scene embedded, nothing loaded from elsewhere
    html = (tmp_path / "ad.html").read_text()
    assert "OfflineLocalView.load(container, { base64Str })" in html and "<title>ad over (R, T): ad = " in html
    assert not re.search(r'<(script|link|img)[^>]+(src|href)="?(https?:)?//', html)
    assert "kitware.github.io/vtk-js/icon" not in html  # the viewer's favicons: empty data URLs instead
    assert f"R {data.r.min():.3g}-{data.r.max():.3g}" in html  # the caption: what the 0-1 axes stand for
    # the same scene exported again (a rerun) gives the same bytes
    plot_surface(data, function, tmp_path / "again.png", html_path=tmp_path / "again.html", window_size=(640, 480))
    assert (tmp_path / "again.html").read_bytes() == (tmp_path / "ad.html").read_bytes()


def test_reproducible_scene_renames_addresses_and_fixes_the_date():
    """Two exports of one scene differ only in VTK's memory addresses and the render window's count."""
    import io
    import json
    import zipfile

    from harness.report.surfaces import reproducible_scene

    def scene(base, window):
        a, b = f"{base:016x}", f"{base + 0x40:016x}"
        return json.dumps({"hashes": {}, "scene": {"parent": "0x0", "id": window, "dependencies": [
            {"parent": a, "id": b, "calls": [["setMapper", [f"instance:${{{b}}}"]]]},
            {"parent": b, "id": f"{b}-dataset", "properties": {"points": {"hash": "80fa39dc56ef89d74411666a0e601e75_2526f"}}}]}}).encode()

    first, second = reproducible_scene(scene(0x55c8716e4be0, 1)), reproducible_scene(scene(0x7f00aa000010, 2))
    assert first == second
    with zipfile.ZipFile(io.BytesIO(first)) as archive:
        assert archive.infolist()[0].date_time == (1980, 1, 1, 0, 0, 0)
        text = archive.read("index.json").decode()
    assert '"instance:${0000000000000002}"' in text and '"0000000000000002-dataset"' in text
    assert "80fa39dc56ef89d74411666a0e601e75_2526f" in text  # content hashes are not addresses: kept


def _magenta_labels(plotter) -> np.ndarray:
    """The plotter's screenshot with the cube axes' labels drawn magenta: a mask of their pixels."""
    for axis in range(3):
        plotter.renderer.cube_axes_actor.GetLabelTextProperty(axis).SetColor(1, 0, 1)
    plotter.render()
    img = plotter.screenshot(return_img=True).astype(int)
    return (img[..., 0] > 150) & (img[..., 1] < 100) & (img[..., 2] > 150)


def _text_heights(mask: np.ndarray, upright_only: bool) -> list[float]:
    """Extent across the line of text of each label in ``mask`` (its glyphs merged by a 5 px dilation):
    the spread of its pixels along the minor principal axis."""
    from scipy import ndimage

    labels, _ = ndimage.label(ndimage.binary_dilation(mask, iterations=5))
    heights = []
    for box in ndimage.find_objects(labels):
        ys, xs = np.nonzero(mask[box])
        if ys.size < 20 or (upright_only and np.ptp(ys) < 2.5 * np.ptp(xs)):
            continue
        xy = np.vstack([xs, ys]).astype(float)
        minor = np.linalg.eigh(np.cov(xy))[1][:, 0]
        heights.append(float(np.ptp(minor @ xy)) + 1)
    return heights


def test_axis_labels_are_at_least_as_tall_as_16_px_text(surface_setup):
    """At the saved size (1024 x 768) the value labels of the upright (z) axis, whose line of text runs
    up the image so that the extent across it is the glyphs' height plus the perspective's slant, are at
    least as tall as the digits of 16 px screen text drawn by the same VTK.  Measured: 16 px text's digits
    12 px; labels at AXIS_FONT_SIZE 18 17-19 px (at the former size 10: 8-11 px)."""
    pytest.importorskip("pyvista")
    import vtk

    from harness.report.surfaces import surface_plotter

    _, data, model = surface_setup
    plotter, _ = surface_plotter(data, model.functions[0], window_size=(1024, 768))
    try:
        heights = _text_heights(_magenta_labels(plotter), upright_only=True)
        for actor in plotter.renderer.GetViewProps():  # the reference alone: 16 px text, magenta
            actor.SetVisibility(False)
        for k, text in enumerate(("0.0147", "0.557", "0.376")):
            ref = vtk.vtkTextActor()
            ref.SetInput(text)
            ref.GetTextProperty().SetFontSize(16)
            ref.GetTextProperty().SetColor(1, 0, 1)
            ref.SetPosition(100 + 250 * k, 300)
            plotter.renderer.AddViewProp(ref)
        plotter.render()
        img = plotter.screenshot(return_img=True).astype(int)
        reference = _text_heights((img[..., 0] > 150) & (img[..., 1] < 100) & (img[..., 2] > 150), upright_only=False)
    finally:
        plotter.close()
    assert len(heights) >= 3 and len(reference) == 3
    assert min(heights) >= max(reference), (heights, reference)


@pytest.mark.requires_chromium
def test_surface_view_renders_in_a_browser(surface_setup, tmp_path):
    """The exported view, opened from disk in headless Chromium (software WebGL), draws the scene."""
    import subprocess

    from PIL import Image

    from conftest import chromium_binary

    _, data, model = surface_setup
    plot_surface(data, model.functions[0], tmp_path / "ad.png", html_path=tmp_path / "ad.html", window_size=(640, 480))
    shot = tmp_path / "shot.png"
    done = subprocess.run([chromium_binary(), "--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader",
                           "--enable-logging=stderr", "--v=0", f"--user-data-dir={tmp_path / 'profile'}",
                           "--virtual-time-budget=5000", f"--screenshot={shot}", "--window-size=800,600",
                           (tmp_path / "ad.html").as_uri()], capture_output=True, text=True, timeout=90)
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    assert "Uncaught" not in done.stderr
    img = np.asarray(Image.open(shot).convert("RGB"), dtype=int)
    coloured = (img.max(axis=2) - img.min(axis=2)) > 40  # the viridis surface and the crimson points
    # measured: 3.0% of the 800 x 600 page is coloured; a page that failed to load is blank (0%)
    assert coloured.mean() > 0.01
