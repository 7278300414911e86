"""Hemisphere quadratures (harness.physics.quadrature): exactness on polynomials, iadpython's Radau rule."""

from __future__ import annotations

import iadpython
import numpy as np
import pytest

from harness.physics.quadrature import hemisphere_quadrature, radau_quadrature


@pytest.mark.parametrize("n", [2, 8, 16, 32])
def test_gauss_rule_integrates_polynomials_of_degree_2n_minus_1(n):
    mu, w = hemisphere_quadrature(n)
    assert mu.shape == w.shape == (n,)
    assert 0.0 < mu[0] and mu[-1] < 1.0 and np.all(np.diff(mu) > 0) and np.all(w > 0)
    for degree in range(2 * n):
        assert np.sum(w * mu**degree) == pytest.approx(1.0 / (degree + 1), rel=1e-12)


@pytest.mark.parametrize("n", [4, 32, 64])
def test_radau_rule_is_exact_for_polynomials_and_contains_the_normal(n):
    nu, weight = radau_quadrature(n)
    assert nu.shape == weight.shape == (n,)
    assert nu[-1] == 1.0 and np.all(np.diff(nu) > 0) and nu[0] > 0
    assert np.all(weight > 0)
    for k in range(2 * n - 1):  # exact up to degree 2n - 2
        assert np.sum(weight * nu**k) == pytest.approx(1.0 / (k + 1), abs=1e-13)


def test_radau_rule_is_iadpythons_rule_where_that_one_is_accurate():
    nu, weight = radau_quadrature(8)
    theirs_nu, theirs_w = iadpython.quadrature.radau(8, a=0, b=1)
    order = np.argsort(theirs_nu)
    np.testing.assert_allclose(theirs_nu[order], nu, atol=1e-10)
    np.testing.assert_allclose(theirs_w[order], weight, atol=1e-10)


def test_radau_rule_needs_two_points():
    with pytest.raises(ValueError, match="n >= 2"):
        radau_quadrature(1)
