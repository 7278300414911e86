"""The fit's stage-by-stage Jacobian against scipy's differences, and the chain's partial reruns
against fresh runs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative

from harness.loop.closed_loop import ADAPTIVE_FREE, DIFF_STEP, _Problem, fit_leaf
from harness.loop.effects import rerun_chain, run_chain
from harness.loop.jacobian import chain_jacobian, chain_runs
from harness.model.biochemistry import DEPTH_FIELDS, LeafBiochemistry

WL = np.arange(400.0, 2451.0, 10.0)
LEAF = LeafBiochemistry(g=0.62, chlorophyll=35.0, carotenoids=8.0, anthocyanins=0.5, brown=0.05, water=0.012,
                        dry_matter=0.005)
MS = ("multiple_scattering", "sphere_detection")
TABLE_SETS = [
    MS + ("coefficient_blend", "surface", "two_layer"),
    MS + ("coefficient_blend", "surface", "bandpass"),
    MS + ("coefficient_blend", "plate_stack"),
    MS + ("dielectric_faces",),
    ("multiple_scattering", "surface"),
]
#: Chains without the slab tables' bilinear cells (single scattering in closed form): smooth.
SMOOTH_SETS = [("sphere_detection",), ("sphere_detection", "surface"), ("sphere_detection", "surface", "bandpass")]


def _problem(effects):
    return _Problem(effects, ADAPTIVE_FREE, LEAF, {"coefficient_blend.prospect5_weight": 0.3}
                    if "coefficient_blend" in effects else {})


def _residual_of(problem):
    def f(x):
        leaf, params = problem.unpack(x)
        sim = run_chain(leaf, WL, problem.effects, params).simulation
        return np.concatenate([sim.reflectance, sim.transmittance])
    return f


def _jacobian(problem, x):
    leaf, params = problem.unpack(x)
    return chain_jacobian(run_chain(leaf, WL, problem.effects, params), x, problem.names, problem.scale,
                          problem.lower, problem.upper, problem.unpack, DIFF_STEP)


def _is_depth(name):
    return name in DEPTH_FIELDS


@pytest.mark.parametrize("effects", TABLE_SETS + SMOOTH_SETS, ids=lambda e: "+".join(e))
def test_other_columns_are_scipys_forward_differences(effects):
    problem = _problem(effects)
    x = problem.x0.copy()
    x[problem.names.index("chlorophyll")] = problem.upper[problem.names.index("chlorophyll")]  # a step turned back
    scipy_jac = approx_derivative(_residual_of(problem), x, method="2-point", rel_step=DIFF_STEP,
                                  bounds=(problem.lower, problem.upper))
    ours = _jacobian(problem, x)
    chained = ("coefficient_blend.prospect5_weight",) if "dielectric_faces" not in effects else ()
    others = [j for j, n in enumerate(problem.names) if not _is_depth(n) and n not in chained]
    assert others
    np.testing.assert_array_equal(ours[:, others], scipy_jac[:, others])


@pytest.mark.parametrize("effects", SMOOTH_SETS, ids=lambda e: "+".join(e))
def test_depth_columns_follow_the_chain_rule(effects):
    # central differences with a small step as the reference; measured: the chain rule within
    # 1.3e-6 of it (its step is 1e-6 in tau), scipy's forward differences within 1.3e-4
    problem = _problem(effects)
    x = problem.x0
    reference = approx_derivative(_residual_of(problem), x, method="3-point", rel_step=1e-5)
    ours = _jacobian(problem, x)
    for j, name in enumerate(problem.names):
        if _is_depth(name):
            scale = np.abs(reference[:, j]).max()
            assert np.abs(ours[:, j] - reference[:, j]).max() < 1e-5 * scale, name


@pytest.mark.parametrize("effects", TABLE_SETS, ids=lambda e: "+".join(e))
def test_depth_columns_on_the_slab_tables(effects):
    # the tables are bilinear on a fine grid: a difference across a cell edge sees a kink, so the
    # forward differences of scipy (steps of 1e-4 in x) differ from the chain rule's (1e-6 in tau) by
    # up to 1.4e-2 of a column's largest value (measured); the columns' shapes agree to 2%
    problem = _problem(effects)
    x = problem.x0
    scipy_jac = approx_derivative(_residual_of(problem), x, method="2-point", rel_step=DIFF_STEP,
                                  bounds=(problem.lower, problem.upper))
    ours = _jacobian(problem, x)
    for j, name in enumerate(problem.names):
        if _is_depth(name):
            scale = np.abs(scipy_jac[:, j]).max()
            assert np.abs(ours[:, j] - scipy_jac[:, j]).max() < 2e-2 * scale, name


@pytest.mark.parametrize("effects", [MS + ("coefficient_blend",), MS + ("coefficient_blend", "surface"),
                                     MS + ("coefficient_blend", "plate_stack"), ("sphere_detection", "coefficient_blend", "surface")],
                         ids=lambda e: "+".join(e))
def test_blend_column_follows_the_chain_rule(effects):
    # the weight's column is the tau_a chain rule plus a difference of the faces in n; measured
    # against scipy's forward difference in w (step 3e-5): within 2.3e-6 to 4.5e-6 of the
    # column's largest value (and within 3e-7 to 2.4e-6 of central differences, scipy's 2.6e-6 to 5.4e-6)
    problem = _problem(effects)
    x = problem.x0
    j = problem.names.index("coefficient_blend.prospect5_weight")
    scipy_jac = approx_derivative(_residual_of(problem), x, method="2-point", rel_step=DIFF_STEP,
                                  bounds=(problem.lower, problem.upper))
    ours = _jacobian(problem, x)
    scale = np.abs(scipy_jac[:, j]).max()
    assert np.abs(ours[:, j] - scipy_jac[:, j]).max() < 2e-5 * scale


@pytest.mark.parametrize("change", [
    {"effect_params": {"surface.alpha_deg": 51.0}},
    {"effect_params": {"surface.n_scale": 1.03}},
    {"effect_params": {"bandpass.fwhm_nm": 7.5, "bandpass.offset_nm": 1.2}},
    {"effect_params": {"bandpass.fwhm_nm": 3.0 + 1e-4}},
    {"effect_params": {"two_layer.absorption_share": 0.3}},
    {"effect_params": {"coefficient_blend.prospect5_weight": 0.7}},
    {"leaf": LEAF.replace(g=0.7)},
    {"leaf": LEAF.replace(water=0.02, scattering_exponent=0.4)},
    {"leaf": LEAF.replace(g=0.7), "effect_params": {"surface.alpha_deg": 51.0}},
], ids=["alpha", "n_scale", "bandpass", "bandpass-step", "two_layer", "blend", "g", "depths", "g+alpha"])
def test_partial_rerun_equals_a_fresh_run(change):
    effects = MS + ("surface", "two_layer", "bandpass", "coefficient_blend")
    start = run_chain(LEAF, WL, effects)
    rerun = rerun_chain(start, **change).simulation
    params = dict(start.values)
    params.update(change.get("effect_params", {}))
    fresh = run_chain(change.get("leaf", LEAF), WL, effects, params).simulation
    np.testing.assert_array_equal(rerun.reflectance, fresh.reflectance)
    np.testing.assert_array_equal(rerun.transmittance, fresh.transmittance)
    assert not np.array_equal(rerun.reflectance, start.simulation.reflectance)


def test_new_depths_equal_a_leaf_with_those_depths():
    start = run_chain(LEAF, WL, MS + ("surface",))
    richer = LEAF.replace(chlorophyll=LEAF.chlorophyll + 5.0)
    fresh = run_chain(richer, WL, MS + ("surface",))
    rerun = rerun_chain(start, depths=(fresh.tau_a, fresh.tau_s)).simulation
    np.testing.assert_array_equal(rerun.reflectance, fresh.simulation.reflectance)


def test_rerun_refuses_depths_with_anything_that_changes_them():
    start = run_chain(LEAF, WL, MS + ("two_layer", "coefficient_blend"))
    with pytest.raises(ValueError, match="not both"):
        rerun_chain(start, leaf=LEAF.replace(water=0.02), depths=(start.tau_a, start.tau_s))
    with pytest.raises(ValueError, match="cannot be combined"):
        rerun_chain(start, effect_params={"coefficient_blend.prospect5_weight": 0.2}, depths=(start.tau_a, start.tau_s))
    with pytest.raises(ValueError, match="belongs to no switched-on effect"):  # as run_chain refuses it
        rerun_chain(start, effect_params={"bandpass.fwhm_nm": 4.0})


def test_chain_runs_counts_one_run_per_depth_group_and_per_other_parameter():
    effects = MS + ("coefficient_blend", "surface", "two_layer")
    names = _problem(effects).names
    # the blend's weight: through tau_a (no run of its own) and one run of the faces
    assert chain_runs(names, effects) == 2 + sum(not _is_depth(n) for n in names)
    assert chain_runs(names, MS + ("coefficient_blend", "two_layer")) == 1 + sum(not _is_depth(n) for n in names)
    assert chain_runs(("chlorophyll", "water"), MS) == 1
    assert chain_runs(("g", "surface.alpha_deg"), MS + ("surface",)) == 2
    assert chain_runs(("g", "coefficient_blend.prospect5_weight"), MS + ("dielectric_faces",)) == 2


def test_new_index_equals_a_table_of_that_index():
    from harness.model.prospect_coefficients import ProspectCoefficients, read_prospect_d

    for effects in (MS + ("surface",), MS + ("plate_stack",)):
        start = run_chain(LEAF, WL, effects)
        index = start.sub.refractive_index * 1.01
        table = read_prospect_d().at(WL)
        own = ProspectCoefficients(table.wavelength_nm, index, table.specific, table.source)
        fresh = run_chain(LEAF, WL, effects, coefficients=own).simulation
        rerun = rerun_chain(start, index=index).simulation
        np.testing.assert_array_equal(rerun.reflectance, fresh.reflectance)
        np.testing.assert_array_equal(rerun.transmittance, fresh.transmittance)
    with pytest.raises(ValueError, match="dielectric_faces"):
        rerun_chain(run_chain(LEAF, WL, MS + ("dielectric_faces",)), index=start.sub.refractive_index)


def test_fit_recovers_a_leaf_of_its_own_model():
    truth = LEAF.replace(chlorophyll=42.0, water=0.015, scattering=1.9)
    effects = MS + ("surface",)
    sim = run_chain(truth, WL, effects, {"surface.alpha_deg": 55.0}).simulation
    fit = fit_leaf(WL, sim.reflectance, sim.transmittance, effects, free=ADAPTIVE_FREE)
    assert fit.rmse_r < 1e-6 and fit.rmse_t < 1e-6
    assert fit.leaf.chlorophyll == pytest.approx(42.0, rel=1e-3)
    assert fit.leaf.water == pytest.approx(0.015, rel=1e-3)
