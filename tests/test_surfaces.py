"""Parameter surfaces: surface functions, the lookup table, the comparison, and the pyvista PNGs.

The surface data here come from the closed-form single-scattering model (the
renderer's oracle), so these tests render no POV-Ray scene and stay fast.
"""

import inspect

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
    html = (tmp_path / "ad.html").read_text()
    assert "<canvas" in html and "<script src" not in html and "ad = " in html
