"""The inverse lookup table: exact nodes, its error on slabs off its branches, the comparison, bad targets.

The table here is built on the closed-form single scattering at a small size
(10 branches, 100 samples, 201 nodes; about 1 s), so no POV-Ray scene renders.
"""

import numpy as np
import pytest

from harness.fit.inverse_table import InverseTable, _unwarp, depths
from harness.fit.inversion import (
    RenderedGrid,
    closed_form_model,
    in_reach,
    invert,
    polynomials_from_fit,
    starting_guess_targets,
)
from harness.fit.surfaces import ParameterTable, compare_inversions, fit_surface_data, fit_surface_functions, held_out_targets
from harness.model.hyperblend import HYPERBLEND, PHYSICAL

SIZE = dict(branches=10, samples=100, nodes=201)


@pytest.fixture(scope="module")
def table():
    return InverseTable.build(HYPERBLEND, model=closed_form_model, **SIZE)


def _rt(p, x):
    out = closed_form_model(p.to_leaf(x))
    return np.asarray(out.reflectance), np.asarray(out.transmittance)


def test_each_cells_first_corner_is_a_node_on_the_model(table):
    covered = np.flatnonzero(np.isfinite(table.cell_error) & ~table.completed)[::97]
    i, j = np.divmod(covered, table.cells)
    tau = depths(table.bilinear[covered, 0], table.tau_max)
    r, t = _rt(HYPERBLEND, HYPERBLEND.from_physical(np.column_stack([tau, table.g[covered]])))
    # Measured: within 1e-8 of the node's (R, T); the build keeps a node within node_tol = 1e-6.
    assert covered.size > 100 and table.completed.any()
    assert np.abs(r - _unwarp(i / table.cells)).max() <= 1e-6
    assert np.abs(t - _unwarp(j / table.cells)).max() <= 1e-6


def test_slabs_between_the_branches_are_inverted_to_their_own_r_and_t(table):
    # Slabs of any g in 0-0.6, not only the branches' 10 values: the table answers with another
    # preimage (its own branch), judged by the R and T it gives back.
    rng = np.random.default_rng(3)
    q = np.column_stack([rng.uniform(0, 3, 300), rng.uniform(0, 3, 300), rng.uniform(0, 0.6, 300)])
    r, t = _rt(HYPERBLEND, HYPERBLEND.from_physical(q))
    inside = table.inside(r, t)
    x = table(r, t)
    assert (x >= HYPERBLEND.search_lower).all() and (x <= HYPERBLEND.search_upper).all()
    assert in_reach(HYPERBLEND, HYPERBLEND.physical(x)).all()
    rr, tt = _rt(HYPERBLEND, x)
    er, et = (rr - r)[inside], (tt - t)[inside]
    # Measured at this size: 98.3% inside; RMSE 4.6e-6 (R), 8.6e-5 (T); largest 3.7e-5, 5.9e-4.
    # Budget: about twice that.
    assert inside.mean() >= 0.95
    assert np.sqrt(np.mean(er**2)) <= 1e-5 and np.sqrt(np.mean(et**2)) <= 2e-4
    assert np.abs(er).max() <= 1e-4 and np.abs(et).max() <= 1.5e-3


def test_physical_and_hyperblend_tables_agree_in_r_and_t():
    physical = InverseTable.build(PHYSICAL, model=closed_form_model, **SIZE)
    hyperblend = InverseTable.build(HYPERBLEND, model=closed_form_model, **SIZE)
    q = np.array([[0.5, 0.5, 0.1], [1.0, 2.0, 0.3], [0.2, 1.0, 0.0], [2.0, 1.0, 0.5]])  # (tau_a, tau_s, g)
    r, t = _rt(PHYSICAL, PHYSICAL.from_physical(q))
    assert physical.inside(r, t).all() and hyperblend.inside(r, t).all()
    a, b = _rt(PHYSICAL, physical(r, t)), _rt(HYPERBLEND, hyperblend(r, t))
    for got in (a, b):
        np.testing.assert_allclose(got[0], r, atol=1e-4)
        np.testing.assert_allclose(got[1], t, atol=1e-4)


def test_inverse_table_in_the_comparison_is_within_twice_the_optimisations_error(table):
    grid = RenderedGrid.build(HYPERBLEND, model=closed_form_model)
    a, ra, ta = starting_guess_targets()
    guess = polynomials_from_fit(HYPERBLEND, a, invert(ra, ta, HYPERBLEND, model=closed_form_model, start=grid))
    data = fit_surface_data(HYPERBLEND, model=closed_form_model, grid=grid, start=guess, r_step=0.01, t_step=0.04)
    lookup = ParameterTable.from_surface_data(data)
    r, t = held_out_targets(grid, lookup, count=40)
    comparison = compare_inversions(r, t, HYPERBLEND, model=closed_form_model, grid=grid,
                                    surfaces=fit_surface_functions(data), table=lookup, inverse_table=table)
    assert [s.method for s in comparison.scores][-1] == "inverse table"
    exact, fast, linear = (comparison.score(m) for m in ("optimisation (grid start)", "inverse table", "lookup table"))
    assert fast.forward_calls == 1 and fast.evaluations == 40  # one render to check, nothing else
    assert exact.parameters_s >= exact.total_s - 1e-9  # an optimisation's parameters cost its whole run
    # Measured: hypot(RMSE R, RMSE T) 0.00512 against the optimisation's 0.00502 (x1.02; 2 of the
    # 40 targets are outside the table's cells, some out of single scattering's reach for both);
    # the Delaunay lookup table 0.039 (x7.8).
    error = {s.method: np.hypot(s.rmse_r, s.rmse_t) for s in comparison.scores}
    assert error["inverse table"] <= 2 * error["optimisation (grid start)"]
    assert error["inverse table"] < error["lookup table"]


def test_bad_targets_get_nan_and_are_not_inside(table):
    r = np.array([np.nan, 0.1, 1.5, -0.1, 0.05])
    t = np.array([0.2, np.nan, 0.1, 0.2, np.inf])
    x = table(r, t)
    assert np.isnan(x[[0, 1, 4]]).all() and np.isfinite(x[[2, 3]]).all()
    assert not table.inside(r, t).any()


def test_a_saved_table_answers_as_the_one_it_was(table, tmp_path):
    table.save(tmp_path / "inverse.npz")
    again = InverseTable.load(tmp_path / "inverse.npz")
    r, t = np.array([0.01, 0.05, 0.2, 0.5]), np.array([0.3, 0.1, 0.05, 0.6])
    np.testing.assert_array_equal(again(r, t), table(r, t))
    np.testing.assert_array_equal(again.inside(r, t), table.inside(r, t))
    assert again.parameterisation is HYPERBLEND and again.evaluations == table.evaluations


@pytest.mark.parametrize("kwargs", [dict(branches=0), dict(samples=1), dict(nodes=1)])
def test_build_refuses_empty_sizes(kwargs):
    with pytest.raises(ValueError, match="need branches"):
        InverseTable.build(PHYSICAL, model=closed_form_model, **kwargs)
