"""Hemisphere quadratures (harness.physics.quadrature): exactness on polynomials, iadpython's Radau rule."""

from __future__ import annotations

import iadpython
import numpy as np
import pytest

from harness.physics.quadrature import dielectric_hemisphere_quadrature, hemisphere_quadrature, radau_quadrature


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


@pytest.mark.parametrize("index", [1.33, 1.45, 1.55])
def test_dielectric_rule_splits_at_the_critical_angle_and_refracts_the_outside_rule(index):
    rule = dielectric_hemisphere_quadrature(8, 6, index)
    critical = np.sqrt(1 - 1 / index**2)
    assert rule.critical == pytest.approx(critical, rel=1e-15)
    assert rule.mu.size == 14 and np.all(np.diff(rule.mu) > 0) and np.all(rule.weight > 0)
    assert (rule.mu[~rule.escaping] < critical).all() and (rule.mu[rule.escaping] > critical).all()
    # Snell's law links every escaping node to its outside node
    np.testing.assert_allclose(index**2 * (1 - rule.mu[rule.escaping] ** 2), 1 - rule.outside**2, rtol=1e-12)
    # each part integrates smooth functions over its own cone; together over (0, 1)
    # (the escape cone's weights are a Gauss rule on a smooth non-polynomial: 2.6e-11 off at n 1.33)
    assert rule.weight.sum() == pytest.approx(1.0, abs=1e-10)
    assert np.sum(rule.weight * rule.mu) == pytest.approx(0.5, abs=1e-13)
    trapped = ~rule.escaping
    assert np.sum(rule.weight[trapped] * rule.mu[trapped] ** 3) == pytest.approx(critical**4 / 4, rel=1e-12)
    # an outgoing flux by either rule: sum w mu f(mu) inside = sum w' mu' f / n**2 outside
    f = np.cos(3 * rule.mu[rule.escaping])
    inside = np.sum(rule.weight[rule.escaping] * rule.mu[rule.escaping] * f)
    assert inside == pytest.approx(np.sum(rule.outside_weight * rule.outside * f) / index**2, rel=1e-13)


def test_dielectric_rule_of_an_index_matched_face_is_the_gauss_rule():
    rule = dielectric_hemisphere_quadrature(8, 4, 1.0)
    mu, w = hemisphere_quadrature(8)
    assert rule.critical == 0.0 and rule.escaping.all()
    # sqrt(1 - (1 - mu**2)) rounds: 3e-14 at most
    np.testing.assert_allclose(rule.mu, mu, rtol=1e-13)
    np.testing.assert_allclose(rule.weight, w, rtol=1e-13)


@pytest.mark.parametrize("args, match", [((8, 4, 0.9), "refractive index"), ((8, 4, float("nan")), "refractive index"),
                                         ((0, 4, 1.4), "n_escaping"), ((8, True, 1.4), "n_trapped")])
def test_dielectric_rule_refuses_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        dielectric_hemisphere_quadrature(*args)
