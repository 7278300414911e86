"""The inversion searched on a surrogate and corrected by the model (output space mapping)."""

import numpy as np
import pytest
from conftest import spread_parameters

from harness.fit.inversion import (
    CONVERGED,
    MAX_ITERATIONS,
    SKIPPED,
    STATIONARY,
    CountingModel,
    RenderedGrid,
    closed_form_model,
    invert,
    make_model,
)
from harness.fit.space_mapping import feasible_targets
from harness.model.hyperblend import HYPERBLEND, PHYSICAL
from harness.model.params import LeafParams
from harness.render.cache import RenderCache


def biased(params: LeafParams):
    """A surrogate that is not the model: the closed form with 2% more scattering and g raised by 0.01."""
    return closed_form_model(LeafParams(params.sigma_a, params.sigma_s * 1.02, np.minimum(params.g + 0.01, 0.99),
                                        params.thickness))


def _targets(p, count, seed, model=closed_form_model):
    """Targets of ``model`` at parameters spread over the search box (g 0-0.8), those with R + T <= 1."""
    out = model(p.to_leaf(spread_parameters(p, count, seed)))
    keep = out.reflectance + out.transmittance <= 1
    return out.reflectance[keep], out.transmittance[keep]


def test_feasible_targets_clip_at_zero_and_scale_onto_r_plus_t_one():
    y = np.array([[0.2, 0.3], [-0.01, 0.5], [0.7, 0.5], [0.0, 1.2]])
    np.testing.assert_allclose(feasible_targets(y), [[0.2, 0.3], [0.0, 0.5], [0.7 / 1.2, 0.5 / 1.2], [0.0, 1.0]])


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL], ids=lambda p: p.name)
def test_a_biased_surrogate_corrected_by_the_model_converges_like_the_direct_fit(p):
    r, t = _targets(p, 60, seed=3)
    r, t = np.append(r, [0.45, np.nan]), np.append(t, [0.45, 0.2])  # out of reach; skipped
    model = CountingModel(closed_form_model)
    fit = invert(r, t, p, model=model, surrogate=biased)
    direct = invert(r, t, p, model=closed_form_model, start=RenderedGrid.build(p, model=closed_form_model))
    reachable = slice(0, r.size - 2)
    # as many targets reached as the direct fit, each within tol on the model itself
    assert (fit.status[reachable] == CONVERGED).sum() >= (direct.status[reachable] == CONVERGED).sum()
    done = fit.status == CONVERGED
    assert np.abs(fit.error_r[done]).max() <= 2.5e-4 and np.abs(fit.error_t[done]).max() <= 2.5e-4
    # out of reach, as close as the direct fit to first order in the surrogate's 2% error: measured
    # 1.6e-5 closer (hyperblend) and 2.6e-5 farther (physical), of a distance of 0.42
    assert fit.status[-2] == STATIONARY and fit.distance[-2] <= direct.distance[-2] + 5e-5
    assert fit.status[-1] == SKIPPED and np.isnan(fit.x[-1]).all()
    # the reported values are the model's, at the reported parameters
    ok = fit.status != SKIPPED
    again = closed_form_model(p.to_leaf(fit.x[ok]))
    np.testing.assert_array_equal(again.reflectance, fit.reflectance[ok])
    # a few model calls of one evaluation per target, not one call per iteration
    assert fit.forward_calls == model.calls == len(fit.history) <= 6
    assert fit.forward_calls < direct.forward_calls / 3
    assert fit.total_evaluations == fit.evaluations.sum() == sum(h["evaluations"] for h in fit.history)


def test_the_model_as_its_own_surrogate_needs_one_correction_at_most():
    r, t = _targets(HYPERBLEND, 20, seed=5)
    r, t = np.append(r, 0.45), np.append(t, 0.45)
    fit = invert(r, t, HYPERBLEND, model=closed_form_model, surrogate=closed_form_model)
    # no defect: the correction refits the same targets and gains nothing
    assert fit.forward_calls <= 2
    assert fit.status[-1] == STATIONARY
    plain = invert(r, t, HYPERBLEND, model=closed_form_model, start=RenderedGrid.build(HYPERBLEND, model=closed_form_model))
    assert (fit.status == CONVERGED).sum() == (plain.status == CONVERGED).sum()


def test_no_correction_left_ends_the_unconverged_targets_as_max_iterations():
    fit = invert([0.45, 0.05], [0.45, 0.02], HYPERBLEND, model=closed_form_model, surrogate=biased, corrections=0)
    assert fit.forward_calls == 1
    assert fit.status[0] == MAX_ITERATIONS
    with pytest.raises(ValueError, match="corrections must be >= 0"):
        invert([0.1], [0.1], HYPERBLEND, model=closed_form_model, surrogate=biased, corrections=-1)


def test_all_targets_skipped_calls_no_model():
    model = CountingModel(closed_form_model)
    fit = invert([np.nan, np.nan], [0.1, 0.2], HYPERBLEND, model=model, surrogate=biased)
    assert model.calls == 0 and (fit.status == SKIPPED).all()
    assert fit.forward_calls == len(fit.history) == 0


def wrong(params: LeafParams):
    """A poor surrogate: absorption 1.3 times too strong, scattering 1.3 times too weak."""
    return closed_form_model(LeafParams(params.sigma_a * 1.3, params.sigma_s / 1.3, params.g, params.thickness))


@pytest.mark.parametrize("p", [HYPERBLEND, PHYSICAL], ids=lambda p: p.name)
def test_a_correction_that_moves_a_target_farther_is_undone(p):
    calls = []

    def model(params):
        calls.append(closed_form_model(params))
        return calls[-1]

    r, t = _targets(p, 60, seed=3)
    r, t = np.append(r, [0.45, 0.3, 0.5]), np.append(t, [0.45, 0.4, 0.1])
    fit = invert(r, t, p, model=model, surrogate=wrong)
    first = np.hypot(calls[0].reflectance - r, calls[0].transmittance - t)  # the surrogate's optimum
    # without the undo, 3 targets of each set ended farther than the first call left them
    assert (fit.distance <= first).all()
    assert (fit.distance < first).sum() >= 0.9 * r.size  # and the corrections help nearly everywhere


class _Counted:
    """A Progress that records what it is told."""

    def __init__(self):
        self.starts, self.advanced, self.closed = [], 0, 0

    def start(self, total, label):
        self.starts.append(total)

    def advance(self, n=1):
        self.advanced += n

    def close(self):
        self.closed += 1


@pytest.mark.parametrize("corrections", [0, 1, 5])
def test_progress_counts_every_valid_target_once(corrections):
    r, t = _targets(HYPERBLEND, 30, seed=9)
    r, t = np.append(r, [0.45, np.nan]), np.append(t, [0.45, 0.1])
    progress = _Counted()
    fit = invert(r, t, HYPERBLEND, model=closed_form_model, surrogate=wrong, corrections=corrections,
                 progress=progress)
    valid = int((fit.status != SKIPPED).sum())
    assert progress.starts == [valid] and progress.advanced == valid and progress.closed == 1


def test_every_surrogate_fit_keeps_the_original_prior(monkeypatch):
    import harness.fit.space_mapping as space_mapping

    priors = []
    real = space_mapping.invert

    def spy(*args, **kwargs):
        priors.append(np.array(kwargs["prior"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(space_mapping, "invert", spy)
    r, t = _targets(HYPERBLEND, 20, seed=13)
    r, t = np.append(r, 0.45), np.append(t, 0.45)
    start = RenderedGrid.build(HYPERBLEND, model=closed_form_model)(r, t)
    elsewhere = np.clip(start + 0.1, HYPERBLEND.search_lower, HYPERBLEND.search_upper)
    invert(r, t, HYPERBLEND, model=closed_form_model, surrogate=wrong, start=start, prior=elsewhere)
    assert len(priors) >= 2  # the first fit and at least one correction
    for prior in priors:  # each correction's rows are a subset of the targets, in order
        rows = [int(np.flatnonzero((elsewhere == row).all(axis=1))[0]) for row in prior]
        assert rows == sorted(rows)
        np.testing.assert_array_equal(prior, elsewhere[rows])


def test_prior_defaults_to_the_start_and_otherwise_pulls_along_the_degenerate_set():
    r, t = _targets(HYPERBLEND, 12, seed=7)
    start = RenderedGrid.build(HYPERBLEND, model=closed_form_model)(r, t)
    plain = invert(r, t, HYPERBLEND, model=closed_form_model, start=start)
    same = invert(r, t, HYPERBLEND, model=closed_form_model, start=start, prior=start)
    np.testing.assert_array_equal(plain.x, same.x)
    # a heavy prior elsewhere moves the fit towards it, and costs fit
    elsewhere = np.clip(start + 0.2 * (HYPERBLEND.search_upper - HYPERBLEND.search_lower), HYPERBLEND.search_lower,
                        HYPERBLEND.search_upper)
    pulled = invert(r, t, HYPERBLEND, model=closed_form_model, start=start, prior=elsewhere, prior_weight=0.3)
    assert np.abs(pulled.x - elsewhere).sum() < np.abs(plain.x - elsewhere).sum()
    with pytest.raises(ValueError, match=r"prior must have shape \(4,\)"):
        invert(r, t, HYPERBLEND, model=closed_form_model, start=start, prior=[0.1, 0.2])


@pytest.mark.requires_povray
def test_renders_corrected_closed_form_matches_the_rendered_fit_in_fewer_calls(tmp_path):
    p = HYPERBLEND
    with make_model("single", cache=RenderCache(tmp_path)) as rendered:
        r, t = _targets(p, 16, seed=11, model=rendered)
        r, t = np.append(r, [0.45, 0.30]), np.append(t, [0.45, 0.10])  # out of reach of single scattering
        counting = CountingModel(rendered)
        fit = invert(r, t, p, model=counting, surrogate=closed_form_model)
        direct = invert(r, t, p, model=rendered, start=RenderedGrid.build(p, model=rendered))
        assert (fit.status[:-2] == CONVERGED).all() and (direct.status[:-2] == CONVERGED).all()
        # out of reach: here 6.9e-3 closer and 2e-7 farther than the rendered fit; the bound is the
        # largest gap over the 2,051 wavelengths of an ANGERS leaf (an03r0001), 6.1e-4 farther
        assert (fit.distance[-2:] <= direct.distance[-2:] + 6.1e-4).all()
        again = rendered(p.to_leaf(fit.x))
        np.testing.assert_array_equal(again.reflectance, fit.reflectance)
        np.testing.assert_array_equal(again.transmittance, fit.transmittance)
        assert fit.forward_calls == counting.calls < direct.forward_calls / 3


def test_the_reproduction_searches_single_scattering_on_the_closed_form_when_asked():
    from harness.fit.reproduce import ReproduceConfig, reproduce
    from harness.report.reproduce import summary

    counted = {}

    def factory(scattering):
        counted[scattering] = CountingModel(biased)  # a model that is not the surrogate
        return counted[scattering]

    config = ReproduceConfig(targets="prospect", leaves=1, step_nm=50, scattering=("single",),
                             parameterisations=("physical",), search="closed-form", surfaces=False,
                             degeneracy_starts=0, profile_effects=False)
    rep = reproduce(config, model_factory=factory)
    fit = rep.run("single", "physical").fit
    assert fit.surrogate_evaluations > 0 and fit.forward_calls <= 6
    # the grid, then the model's corrections only: one evaluation per target and call
    assert counted["single"].calls == 1 + fit.forward_calls
    assert "corrected by renders" in summary(rep)
    with pytest.raises(ValueError, match="search must be one of"):
        ReproduceConfig(search="scipy")


@pytest.mark.slow  # about 90 s: a coarse order table, then multiple-scattering renders
@pytest.mark.requires_povray
def test_multiple_scattering_fitted_on_a_coarse_order_table_and_corrected_by_its_renders(tmp_path):
    """The order table (4 streams, 16 depth nodes, 8 tau x 9 u x 6 g nodes; 15 s to build) as
    the surrogate, POV-Ray's multiple scattering at the default discretisation as the model.
    Measured (2026-12-21): 4 of 4 rendered targets converged in 6 render calls, where the table
    alone is 2.7e-3 off the renders at the fitted points."""
    from harness.render.multiple_scattering import OrdersQuality
    from harness.render.order_table import build_tabulated_model
    from harness.render.tabulated import TableAxes

    cache = RenderCache(tmp_path)
    coarse = OrdersQuality(streams=4, forward_streams=4, depth_nodes=16, thick_depth_nodes=16)
    axes = TableAxes(tau=np.geomspace(0.02, 12.0, 8), u=np.linspace(0.0, 1.0, 9),
                     g=np.array([0.0, 0.3, 0.6, 0.8, 0.95, 0.99]))  # the physical search box: tau <= 12
    table = build_tabulated_model(axes, quality=coarse, cache=cache, workers=2)
    with make_model("multiple", cache=cache) as rendered:
        q = np.array([[0.3, 1.5, 0.3], [0.5, 2.5, 0.5], [1.0, 1.0, 0.2], [0.3, 0.8, 0.6]])  # tau_a, tau_s, g
        truth = rendered(PHYSICAL.to_leaf(PHYSICAL.from_physical(q)))
        counting = CountingModel(rendered)
        fit = invert(truth.reflectance, truth.transmittance, PHYSICAL, model=counting, surrogate=table)
        assert (fit.status == CONVERGED).all() and fit.forward_calls == counting.calls <= 6
        off = table(PHYSICAL.to_leaf(fit.x))
        gap = np.maximum(np.abs(off.reflectance - fit.reflectance), np.abs(off.transmittance - fit.transmittance))
        assert gap.max() > 2.5e-4  # the table alone would not have reached the targets
