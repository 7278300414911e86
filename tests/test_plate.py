"""Plate optics (harness.physics.plate) against Fresnel's equations and PROSPECT's plate."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from harness.model.params import LeafParams
from harness.physics.plate import Body, add_interfaces, add_layers, average_transmissivity
from harness.physics.slab_table import AddingDoublingTable, adding_doubling_optics


def _fresnel_transmissivity(theta, n):
    """Unpolarised Fresnel transmissivity air -> n at incidence angle theta (rad)."""
    cos_i = np.cos(theta)
    cos_t = np.sqrt(1.0 - (np.sin(theta) / n) ** 2)
    rs = ((cos_i - n * cos_t) / (cos_i + n * cos_t)) ** 2
    rp = ((n * cos_i - cos_t) / (n * cos_i + cos_t)) ** 2
    return 1.0 - 0.5 * (rs + rp)


@pytest.mark.parametrize("n", [1.3, 1.45, 1.6])
@pytest.mark.parametrize("alpha_deg", [5.0, 40.0, 59.0, 89.0, 90.0])
def test_average_transmissivity_is_the_cone_average_of_fresnel(alpha_deg, n):
    """t_av(alpha) = int_0^alpha T(theta) sin cos dtheta / int_0^alpha sin cos dtheta (Stern 1964)."""
    alpha = np.deg2rad(alpha_deg)
    integral = quad(lambda th: _fresnel_transmissivity(th, n) * np.sin(th) * np.cos(th), 0.0, alpha,
                    epsabs=1e-14, epsrel=1e-13)[0]
    # measured: 5.5e-14 relative at worst (5 deg, where the closed form cancels most)
    assert average_transmissivity(alpha_deg, n) == pytest.approx(integral / (0.5 * np.sin(alpha) ** 2), rel=1e-12)


def test_average_transmissivity_at_normal_incidence_and_on_arrays():
    # a narrow cone is the normal-incidence value 1 - ((n - 1)/(n + 1))^2 (measured 5e-10 off at 1 deg)
    assert average_transmissivity(1.0, 1.5) == pytest.approx(0.96, abs=1e-8)
    n = np.array([1.3, 1.45, 1.6])
    np.testing.assert_allclose(average_transmissivity(40.0, n),
                               [average_transmissivity(40.0, float(x)) for x in n], rtol=1e-15)
    for alpha in (0.0, -5.0, 91.0):
        with pytest.raises(ValueError, match="alpha_deg"):
            average_transmissivity(alpha, 1.5)


def test_interfaces_reduce_to_prospects_plate():
    """A body that only transmits diffusely with transmissivity tau is Allen's plate."""
    from prosail.prospect_d import refl_trans_one_layer

    n = np.array([1.45, 1.5])
    tau = np.array([0.3, 0.8])
    zero = np.zeros(2)
    body = Body(r=zero, t_diffuse=tau, t_direct=zero, rd_top=zero, rd_bottom=zero, td=tau)
    r, t, _ = add_interfaces(body, n, 40.0)
    _, _, ra, ta, _ = refl_trans_one_layer(40.0, n, tau)
    np.testing.assert_allclose(r, ra, rtol=1e-12)
    np.testing.assert_allclose(t, ta, rtol=1e-12)


def test_interfaces_conserve_energy_without_absorption():
    p = LeafParams(sigma_a=0.0, sigma_s=[0.5, 2.0, 10.0], g=0.5)
    body = Body.from_slab(adding_doubling_optics(p))
    r, t, unscattered = add_interfaces(body, np.full(3, 1.45), 40.0)
    np.testing.assert_allclose(r + t, 1.0, atol=1e-4)
    assert np.all(unscattered <= t)


def test_two_layers_conserve_energy_and_equal_halves_are_close_to_one_slab():
    tab = AddingDoublingTable()
    whole = LeafParams(sigma_a=[0.0, 0.2, 2.0], sigma_s=[3.0, 3.0, 3.0], g=0.5)
    half = LeafParams(sigma_a=whole.sigma_a / 2, sigma_s=whole.sigma_s / 2, g=0.5)
    stacked = add_layers(Body.from_slab(tab(half)), Body.from_slab(tab(half)))
    one = tab(whole)
    assert stacked.r[0] + stacked.t_diffuse[0] + stacked.t_direct[0] == pytest.approx(1.0, abs=1e-4)
    # the two-stream assumption between the layers: measured 1.1e-2 in R (tau_s 3, no absorption)
    assert np.abs(stacked.r - one.reflectance).max() < 0.015
    assert np.abs(stacked.t_diffuse + stacked.t_direct - one.transmittance).max() < 0.015
    # asymmetry: absorbers on top lower R seen from above, not the diffuse R from below
    top = LeafParams(sigma_a=[1.5], sigma_s=[1.5], g=0.5)
    low = LeafParams(sigma_a=[0.1], sigma_s=[1.5], g=0.5)
    asym = add_layers(Body.from_slab(tab(top)), Body.from_slab(tab(low)))
    assert asym.rd_top[0] < asym.rd_bottom[0]


def test_repeated_transmissivities_are_prosails_and_cannot_be_changed_by_a_caller():
    from prosail.prospect_d import calctav

    from harness.physics.plate import average_transmissivity

    n = np.linspace(1.3, 1.6, 41).reshape(41, 1)
    first = average_transmissivity(40.0, n)
    again = average_transmissivity(40.0, n.copy())  # the same indices: read from the memo
    assert first.shape == (41, 1) and np.array_equal(again, calctav(40.0, n))
    with pytest.raises(ValueError):
        again += 1.0  # shared between callers, so read-only
    assert np.asarray(average_transmissivity(90.0, 1.45)).shape == ()


@pytest.mark.parametrize("alpha_deg", [1.0, 40.0, 59.0, 90.0])
def test_transmissivity_is_prosails_to_the_last_bit(alpha_deg):
    """The index terms shared by the cone and the diffuse transmissivity change no operation of
    PROSPECT's tav: every bit as prosail's calctav, over indices 1.0001-2.5."""
    from prosail.prospect_d import calctav

    n = np.random.default_rng(7).uniform(1.0001, 2.5, 4000)
    ours = average_transmissivity(alpha_deg, n)
    assert np.array_equal(ours.view(np.int64), np.asarray(calctav(alpha_deg, n), dtype=float).view(np.int64))
