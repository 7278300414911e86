"""The batched per-wavelength fit: recovery of rendered targets, honesty out of reach, batching."""

import numpy as np
import pytest
from conftest import spread_parameters

from harness.render.cache import RenderCache
from harness.model.hyperblend import HYPERBLEND, PHYSICAL
from harness.fit.inversion import (
    CONVERGED,
    SKIPPED,
    CountingModel,
    RenderedGrid,
    TargetError,
    closed_form_model,
    fit_starting_guess,
    invert,
    make_model,
)
from harness.model.params import LeafParams


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    with make_model("single", cache=RenderCache(tmp_path_factory.mktemp("render-cache"))) as rendered:
        yield rendered


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL], ids=lambda p: p.name)
def test_recovers_targets_rendered_by_the_forward_model(model, p):
    x_true = spread_parameters(p, 18, seed=11)
    rendered = model(p.to_leaf(x_true))
    r, t = rendered.reflectance, rendered.transmittance
    keep = r + t <= 1
    counting = CountingModel(model)
    fit = invert(r[keep], t[keep], p, model=counting, start=RenderedGrid.build(p, model=counting))
    assert (fit.status == CONVERGED).all(), fit.status
    assert np.abs(fit.error_r).max() < 1e-3 and np.abs(fit.error_t).max() < 1e-3
    # the reported R, T are the renders of the reported parameters
    again = model(p.to_leaf(fit.x))
    np.testing.assert_array_equal(again.reflectance, fit.reflectance)
    np.testing.assert_array_equal(again.transmittance, fit.transmittance)
    # one forward call per iteration (plus the grid), every unfinished problem in it
    assert fit.forward_calls == fit.iterations.max() == len(fit.history)
    for k, batch in enumerate(fit.history):
        assert batch["active"] == int((fit.iterations > k).sum())
    assert counting.calls == fit.forward_calls + 1
    assert fit.renders >= fit.forward_calls


def test_out_of_reach_target_returns_the_closest_point_with_its_residual():
    # single scattering cannot reach min(R, T) > 0.1: a near-infrared leaf is out of reach
    r = np.array([0.45, 0.05, np.nan])
    t = np.array([0.45, 0.02, 0.3])
    grid = RenderedGrid.build("hyperblend", model=closed_form_model)
    fit = invert(r, t, "hyperblend", model=closed_form_model, start=grid)
    assert fit.status[0] != CONVERGED and fit.status[1] == CONVERGED and fit.status[2] == SKIPPED
    assert fit.distance[0] > 0.3  # honest residual, not a failure
    assert np.isnan(fit.x[2]).all() and np.isnan(fit.reflectance[2])
    exact = closed_form_model(HYPERBLEND.to_leaf(fit.x[:2]))
    np.testing.assert_allclose(exact.reflectance, fit.reflectance[:2])
    # no grid point is much closer than the fit (it found the reachable set's edge)
    best = np.hypot(grid.reflectance - 0.45, grid.transmittance - 0.45).min()
    assert fit.distance[0] <= best + 1e-6
    assert fit.counts() == {"converged": 1, "stationary": 1, "max-iterations": 0, "skipped": 1} or fit.status[0] == "max-iterations"


@pytest.mark.parametrize(
    "r, t, message",
    [([0.6], [0.5], "R \\+ T > 1"), ([-0.1], [0.5], "negative reflectance"), ([0.1], [-1e-3], "negative transmittance"),
     ([0.1, 0.2], [0.1], "reflectance has 2 values")],
)
def test_impossible_targets_are_refused(r, t, message):
    with pytest.raises(TargetError, match=message):
        invert(r, t, model=closed_form_model)


def test_broyden_and_finite_differences_agree_and_broyden_is_cheaper():
    x_true = spread_parameters(PHYSICAL, 60, seed=2)
    rt = closed_form_model(PHYSICAL.to_leaf(x_true))
    keep = rt.reflectance + rt.transmittance <= 1
    r, t = rt.reflectance[keep], rt.transmittance[keep]
    grid = RenderedGrid.build(PHYSICAL, model=closed_form_model)
    fits = {j: invert(r, t, PHYSICAL, model=closed_form_model, start=grid, jacobian=j) for j in ("broyden", "fd")}
    for fit in fits.values():
        assert (fit.status == CONVERGED).mean() > 0.95
        assert max(fit.rmse()) < 3e-4
    assert fits["broyden"].total_evaluations < fits["fd"].total_evaluations


def _least_squares_problems(p, seed, count=12):
    """Reachable closed-form targets and starts within 0.1 of the truth in the unit box (same basin for both
    optimisers): (y (W, 2), u0 (W, n))."""
    rng = np.random.default_rng(seed)
    lo, span = p.search_lower, p.search_upper - p.search_lower
    u_true = rng.uniform(0.15, 0.85, (count, p.size))
    rt = closed_form_model(p.to_leaf(lo + span * u_true))
    y = np.column_stack([rt.reflectance, rt.transmittance])
    keep = y.sum(axis=1) <= 1
    u0 = np.clip(u_true[keep] + rng.uniform(-0.1, 0.1, (keep.sum(), p.size)), 0.0, 1.0)
    return y[keep], u0


def _least_squares_reference(p, y, u0, prior_weight):
    """scipy's trust-region reflective least squares on invert's own cost, in the same unit box:
    residual vector (R - R_m, T - T_m, w (u - u0)); (W, n) minimisers u*, (W,) costs, (W, 2) R and T at u*."""
    from scipy.optimize import least_squares

    lo, span = p.search_lower, p.search_upper - p.search_lower
    u_s, c_s, f_s = [], [], []
    for target, start in zip(y, u0):
        def residual(u, target=target, start=start):
            rt = closed_form_model(p.to_leaf(lo + span * u))
            return np.concatenate([[rt.reflectance[0] - target[0], rt.transmittance[0] - target[1]],
                                   prior_weight * (u - start)])

        res = least_squares(residual, start, bounds=(0.0, 1.0), method="trf", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        assert res.status > 0 and res.optimality < 1e-12
        u_s.append(res.x)
        c_s.append(res.cost)
        f_s.append(res.fun[:2] + target)
    return np.array(u_s), np.array(c_s), np.array(f_s)


def _cost(p, fit, y, u0, prior_weight):
    """invert's cost |f - y|^2 / 2 + w^2 |u - u0|^2 / 2 at the fitted points."""
    u = (fit.x - p.search_lower) / (p.search_upper - p.search_lower)
    f = np.column_stack([fit.reflectance, fit.transmittance])
    return 0.5 * ((f - y) ** 2).sum(axis=1) + 0.5 * prior_weight**2 * ((u - u0) ** 2).sum(axis=1)


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL], ids=lambda p: p.name)
def test_invert_reaches_the_residuals_of_scipy_least_squares(p):
    """Default settings: within tol of every target, as scipy's minimiser of the same cost is.

    The convergence test is max(|dR|, |dT|) <= tol, so invert's R, T lie within tol of the target and
    within tol + |f(u*) - y| of scipy's; its cost cannot be below scipy's minimum.  (Its parameters stop
    where the residual test first passes, which along the degenerate directions is not u*: compared below,
    after running to stationarity.)
    """
    tol, w = 2.5e-4, 1e-3
    y, u0 = _least_squares_problems(p, seed=3)
    lo, span = p.search_lower, p.search_upper - p.search_lower
    fit = invert(y[:, 0], y[:, 1], p, model=closed_form_model, start=lo + span * u0, tol=tol, prior_weight=w)
    _, c_s, f_s = _least_squares_reference(p, y, u0, w)
    assert (fit.status == CONVERGED).all(), fit.status
    f_o = np.column_stack([fit.reflectance, fit.transmittance])
    assert np.abs(f_o - y).max() <= tol
    bias = np.abs(f_s - y).max(axis=1)  # what the prior leaves at scipy's minimum (a few 1e-6)
    assert bias.max() < 0.1 * tol
    assert (np.abs(f_o - f_s).max(axis=1) <= tol + bias).all()
    assert (_cost(p, fit, y, u0, w) >= c_s * (1 - 1e-9)).all()


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL], ids=lambda p: p.name)
def test_invert_run_to_stationarity_finds_the_parameters_of_scipy_least_squares(p):
    """With the residual test off (tol 1e-12, below what the prior's bias allows) a problem stops only as
    ``stationary``: its last step with a fresh Jacobian lowered the cost by less than ftol of itself.

    Budget: the cost left above the minimum C* is then at most K ftol C* (the damping makes the last step
    gain a fraction of the remaining gap; K = 10 covers the largest measured, 7.6 over 233 targets of
    10 seeds and both parameterisations), and since the Hessian J^T J + w^2 I >= w^2 I,
    |u - u*| <= sqrt(2 K ftol C*) / w in the unit box.
    """
    ftol, w, K = 1e-3, 1e-3, 10.0
    y, u0 = _least_squares_problems(p, seed=3)
    lo, span = p.search_lower, p.search_upper - p.search_lower
    fit = invert(y[:, 0], y[:, 1], p, model=closed_form_model, start=lo + span * u0, tol=1e-12, ftol=ftol,
                 prior_weight=w, max_iterations=400)
    u_s, c_s, _ = _least_squares_reference(p, y, u0, w)
    assert (fit.status == "stationary").all(), fit.status
    c_o = _cost(p, fit, y, u0, w)
    assert (c_o >= c_s * (1 - 1e-9)).all() and (c_o <= c_s * (1 + K * ftol)).all()
    distance = np.linalg.norm((fit.x - lo) / span - u_s, axis=1)
    assert (distance <= np.sqrt(2 * K * ftol * c_s) / w).all(), distance / (np.sqrt(2 * K * ftol * c_s) / w)


def test_start_polynomials_from_synthetic_targets():
    guess = fit_starting_guess("hyperblend", model=closed_form_model, degree=3,
                               start=RenderedGrid.build("hyperblend", model=closed_form_model))
    assert guess.coefficients.shape == (4, 4)
    fit = guess.sample_fit
    reachable = guess.absorption >= 0.85  # r = t <= 0.075
    assert (fit.status[reachable] == CONVERGED).all()
    x0 = guess(np.array([0.05, 0.4]), np.array([0.02, 0.5]))
    assert x0.shape == (2, 4)
    assert (x0 >= HYPERBLEND.search_lower).all() and (x0 <= HYPERBLEND.search_upper).all()
    # usable as a start
    res = invert([0.05], [0.03], "hyperblend", model=closed_form_model, start=guess)
    assert res.status[0] == CONVERGED


def test_degenerate_starts_give_different_parameters_of_equal_fit():
    """The starting point picks which of the equivalent HyperBlend points is returned."""
    target = closed_form_model(LeafParams(300.0, 800.0, 0.3, 0.002))
    starts = np.array([[0.3, 0.5, 0.6, 0.3], [0.8, 0.3, 0.6, 0.1]])
    fit = invert(np.repeat(target.reflectance, 2), np.repeat(target.transmittance, 2), "hyperblend",
                 model=closed_form_model, start=starts)
    assert (fit.status == CONVERGED).all()
    assert np.abs(fit.x[0] - fit.x[1]).max() > 0.1  # different (ad, sd, ai, mf)


def test_scattering_model_is_one_argument(monkeypatch):
    """make_model / invert(scattering=...) reach forward(..., scattering=...) with one open backend."""
    import harness.render.forward as forward_module

    seen = []

    def fake_forward(params, quality=None, *, cache=None, workers=None, timeout_s=600.0, backend=None,
                     scattering="single", detector="nadir"):
        seen.append((scattering, backend, len(params)))
        return closed_form_model(params)

    monkeypatch.setattr(forward_module, "forward", fake_forward)
    assert make_model("single").scattering == "single"
    with pytest.raises(ValueError, match="unknown scattering model"):
        make_model("double")
    fit = invert([0.05, 0.03], [0.02, 0.04], scattering="multiple", start=[0.3, 0.4, 0.6, 0.3])
    assert fit.scattering == "multiple" and (fit.status == CONVERGED).all()
    assert {s for s, _, _ in seen} == {"multiple"} and len(seen) == fit.forward_calls
    assert len({id(b) for _, b, _ in seen}) == 1  # one backend for every iteration
    assert sum(n for _, _, n in seen) == fit.total_evaluations


class _Backend:
    """A backend that records being closed, and can fail to close."""

    def __init__(self, fail=False):
        self.closed = 0
        self.fail = fail

    def close(self):
        self.closed += 1
        if self.fail:
            raise RuntimeError("scheduler gone")


@pytest.fixture
def opened(monkeypatch):
    """Backends that RenderModel opens, in order."""
    import harness.render.backend as backends
    import harness.render.forward as forward_module

    made = []

    def get_backend(scheduler=None, workers=None, **kwargs):
        made.append(_Backend(fail=scheduler == "failing"))
        return made[-1]

    monkeypatch.setattr(backends, "get_backend", get_backend)
    monkeypatch.setattr(forward_module, "forward", lambda params, quality=None, **kw: closed_form_model(params))
    return made


def test_render_model_closes_what_it_opened_and_reports_close_errors(opened):
    leaf = LeafParams(1.0, 2.0, 0.3)
    with make_model("single") as m:
        m(leaf)
        m(leaf)
    assert len(opened) == 1 and opened[0].closed == 1
    m.close()  # again: nothing left to close
    assert opened[0].closed == 1
    given = _Backend()
    with make_model("single", backend=given) as m:
        m(leaf)
    assert given.closed == 0 and len(opened) == 1  # a given backend stays open
    failing = make_model("single", scheduler="failing")
    failing(leaf)
    with pytest.raises(RuntimeError, match="scheduler gone"):
        failing.close()


def test_render_model_dropped_open_closes_its_backend_with_a_warning(opened):
    import gc

    m = make_model("single")
    m(LeafParams(1.0, 2.0, 0.3))
    with pytest.warns(ResourceWarning, match="without close"):
        del m
        gc.collect()
    assert opened[0].closed == 1


def test_invert_and_grid_close_the_model_they_make(opened):
    invert([0.05], [0.03], "physical", start=[300.0, 800.0, 0.3])
    RenderedGrid.build("physical", depths=[0.1, 1.0], g=[0.3])
    assert [b.closed for b in opened] == [1, 1]


@pytest.mark.slow  # about 40 s: the whole reproduce command, renders and fits
def test_reproduce_command_writes_every_artefact(tmp_path):
    """`python -m harness reproduce` on the embedded PROSPECT-D default (no data outside the repository)."""
    import json

    from harness.cli import main

    results = tmp_path / "results"
    argv = ["reproduce", "--targets", "prospect", "--leaves", "2", "--step", "100", "--wl-max", "2300", "--scattering", "single",
            "--parameterisation", "hyperblend", "--max-iterations", "6", "--lattice-step", "0.01", "0.08",
            "--comparison-targets", "0", "--degeneracy-starts", "0", "--results", str(results), "--cache", str(tmp_path / "cache")]
    assert main(argv) == 0
    folder = results / "reproduce-prospect"
    names = {p.name for p in folder.iterdir()}
    expected = {"fig3_starting_guess_hyperblend.png", "fig4_mean_std_hyperblend.png", "fig5_errors_hyperblend.png",
                "fig6_parameters_hyperblend.png", "rmse.csv", "leaf_rmse.csv", "starting_guess.csv",
                "fits_single_hyperblend.csv", "surface_functions.csv",
                "surface_points_single_hyperblend.csv", "summary.md", "manifest.json"}
    assert expected <= names
    assert {f"surface_single_hyperblend_{p}.{ext}" for p in ("ad", "sd", "ai", "mf") for ext in ("png", "html")} <= names
    rmse = (folder / "rmse.csv").read_text().splitlines()
    assert rmse[0].startswith("scattering,parameterisation,leaves,wavelengths,rmse_r,rmse_t")
    assert rmse[1].startswith("single,hyperblend,2,20,")
    summary = (folder / "summary.md").read_text()
    assert "| paper (Blender, 28 birch leaves) | hyperblend | 0.0010 | 0.0008 |" in summary
    assert "| single | hyperblend |" in summary
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["targets"]["ids"] == ["prospect-d-000", "prospect-d-001"]
    assert set(manifest["outputs"]) == names - {"manifest.json", "run.json"}
    assert manifest["unavailable_scattering"] == {}


@pytest.mark.slow  # about 25 s: every run of the pipeline, on the closed form
def test_reproduce_pipeline_values_on_the_closed_form():
    """The pipeline's numbers without renders: degeneracy spread, tables and figures for every run."""
    from harness.fit.reproduce import ReproduceConfig, reproduce
    from harness.report.reproduce import figures, summary, tables

    config = ReproduceConfig(targets="prospect", leaves=2, step_nm=20, scattering=("single",), comparison_targets=20,
                             lattice_step=(0.02, 0.1))
    rep = reproduce(config, model_factory=lambda scattering: closed_form_model)
    assert [r.label for r in rep.runs] == ["single scattering, hyperblend", "single scattering, physical"]
    hb = rep.run("single", "hyperblend")
    assert hb.sim_r.shape == (2, 96)
    # the degenerate parameters spread across starts while R and T agree to the tolerance
    spread = hb.degeneracy.spread()
    assert spread["R"] <= 2 * config.tol and spread["T"] <= 2 * config.tol
    assert spread["mf"] > 0.05 and spread["tau_s"] > 0.05
    names = set(tables(rep)) | set(figures(rep))
    assert {"rmse.csv", "degeneracy.csv", "inversion_comparison.csv", "fig4_mean_std_physical.png"} <= names
    assert "## Parameter surfaces and fast inversion" in summary(rep)
    # single scattering's inverse table is built on the closed form and scored beside the optimisation
    assert hb.inverse_table is not None and hb.comparison.score("inverse table").forward_calls == 1
    header, rows = tables(rep)["inversion_comparison.csv"]
    assert sum(row[header.index("method")] == "inverse table" for row in rows) == 2
    assert "Building the inverse tables" in summary(rep)
