"""The batched per-wavelength fit: recovery of rendered targets, honesty out of reach, batching."""

import numpy as np
import pytest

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
    return make_model("single", cache=RenderCache(tmp_path_factory.mktemp("render-cache")))


def _synthetic(p, count, seed):
    """Parameters spread over the search box and their targets, from the closed form (the render's oracle)."""
    rng = np.random.default_rng(seed)
    x = p.search_lower + (p.search_upper - p.search_lower) * rng.uniform(0.05, 0.95, (count, p.size))
    if p is HYPERBLEND:
        x[:, 2] = rng.uniform(0.5, 0.9, count)  # g up to 0.8
    else:
        x[:, 2] = rng.uniform(0.0, 0.8, count)
    return x


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL], ids=lambda p: p.name)
def test_recovers_targets_rendered_by_the_forward_model(model, p):
    x_true = _synthetic(p, 18, seed=11)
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
    x_true = _synthetic(PHYSICAL, 60, seed=2)
    rt = closed_form_model(PHYSICAL.to_leaf(x_true))
    keep = rt.reflectance + rt.transmittance <= 1
    r, t = rt.reflectance[keep], rt.transmittance[keep]
    grid = RenderedGrid.build(PHYSICAL, model=closed_form_model)
    fits = {j: invert(r, t, PHYSICAL, model=closed_form_model, start=grid, jacobian=j) for j in ("broyden", "fd")}
    for fit in fits.values():
        assert (fit.status == CONVERGED).mean() > 0.95
        assert max(fit.rmse()) < 3e-4
    assert fits["broyden"].total_evaluations < fits["fd"].total_evaluations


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
    assert set(manifest["outputs"]) == names - {"manifest.json"}
    assert manifest["unavailable_scattering"] == {}


def test_reproduce_pipeline_values_on_the_closed_form():
    """The pipeline's numbers without renders: degeneracy spread, tables and figures for every run."""
    from harness.fit.reproduce import ReproduceConfig, figures, reproduce, summary, tables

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
