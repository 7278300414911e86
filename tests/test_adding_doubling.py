"""The adding-doubling oracle (harness.physics.adding_doubling) against exact results.

References that no part of the code under test computes:

* single scattering, in closed form (hemispherical fluxes derived below; nadir
  factors from harness.physics.single_scattering), exact in the limit omega -> 0;
* S. Chandrasekhar (1960), Radiative Transfer, Dover: the semi-infinite
  isotropic slab reflects ``1 - H(1) sqrt(1 - omega)`` of a normal beam and has
  the nadir reflectance factor ``omega H(1)**2 / 8`` (from his
  ``I(0, mu) = F/4 omega mu0/(mu + mu0) H(mu) H(mu0)``), with his H-function,
  computed here from its integral equation and checked against his tabulated
  conservative value H(1) = 2.90781;
* the diffusion asymptote of a thick conservative isotropic slab (van de Hulst
  1980, Multiple Light Scattering): ``T(mu0) = 4 K(mu0) / (3 (tau + 2 q0))``,
  escape function ``K(mu) = sqrt(3) H(mu) / 4`` (normalised, 2 int K mu dmu = 1),
  extrapolation length q0 = 0.710446 (Hopf's constant);
* energy conservation and the omega = 0 limit.

Tolerances are the measured accuracy with margin (module docstring of
harness.physics.adding_doubling), never the code's own output.
"""

from __future__ import annotations

import math

import iadpython
import numpy as np
import pytest
from scipy.integrate import quad

from harness.physics.adding_doubling import (
    index_matched_fluxes,
    stacked_slabs_fluxes,
    MAX_QUAD_PTS,
    AddingDoublingResult,
    _openblas_thread_controls,
    slab_adding_doubling,
    single_threaded_blas,
    slab_nadir_adding_doubling,
)
from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance
from harness.physics.phase import henyey_greenstein
from harness.physics.quadrature import hemisphere_quadrature
from harness.physics.single_scattering import slab_single_scattering

#: Chandrasekhar (1960), Table XI: H(1) for conservative isotropic scattering.
H1_CONSERVATIVE = 2.90781
#: Hopf's constant q(infinity), the extrapolation length of the Milne problem.
HOPF_Q0 = 0.7104461


def _slabs(albedo, tau, g) -> LeafParams:
    """Slabs of unit thickness with the given albedo, optical thickness and g (broadcast)."""
    albedo, tau, g = np.broadcast_arrays(
        np.asarray(albedo, float), np.asarray(tau, float), np.asarray(g, float)
    )
    return LeafParams(sigma_a=(1.0 - albedo) * tau, sigma_s=albedo * tau, g=g)


def _grid(*axes):
    """Cartesian product of the axes, flattened (one array per axis)."""
    return [a.ravel() for a in np.meshgrid(*axes, indexing="ij")]


def single_scattering_hemispherical(albedo: float, tau: float, g: float):
    """Once-scattered hemispherical reflectance and transmittance (unitless).

    Beam of irradiance E along the inward normal, attenuated to optical depth t as
    exp(-t); scattering into a direction of cosine mu (to the normal of the exit
    face) and escaping with exp(-(path)/mu).  Radiance leaving the lit face,
    L(mu) = E omega int_0^tau p(-mu) exp(-t) exp(-t/mu) dt/mu, and the flux
    int L mu dOmega = 2 pi int_0^1 L mu dmu give

        R = 2 pi omega int_0^1 p(-mu) mu / (1 + mu) (1 - exp(-tau (1 + 1/mu))) dmu
        T = 2 pi omega int_0^1 p(+mu) mu / (1 - mu) (exp(-tau) - exp(-tau/mu)) dmu

    (the far face: exp(-t - (tau - t)/mu) integrated over t; at mu = 1 the
    integrand of T is p(1) tau exp(-tau)).  p: normalised HG, 1/sr.  Thin isotropic
    check: R = T = omega tau / 2.
    """

    def reflected(mu):
        return henyey_greenstein(-mu, g) * mu / (1.0 + mu) * -math.expm1(-tau * (1.0 + 1.0 / mu))

    def transmitted(mu):
        if mu >= 1.0:
            return henyey_greenstein(1.0, g) * tau * math.exp(-tau)
        return (
            henyey_greenstein(mu, g) * mu / (1.0 - mu)
            * math.exp(-tau) * -math.expm1(-tau * (1.0 - mu) / mu)
        )

    options = dict(epsabs=1e-14, epsrel=1e-11, limit=400)
    r = quad(reflected, 0.0, 1.0, **options)[0]
    t = quad(transmitted, 0.0, 1.0, points=[0.9, 0.99], **options)[0]
    return 2.0 * math.pi * albedo * r, 2.0 * math.pi * albedo * t


def chandrasekhar_h1(albedo: float, n: int = 100) -> float:
    """H(mu = 1) for isotropic scattering of single-scattering albedo ``albedo``.

    Solves H(mu) = 1 + (omega / 2) mu H(mu) int_0^1 H(mu') / (mu + mu') dmu' on n
    Gauss-Legendre nodes by Newton's method, then evaluates the equation at mu = 1.
    """
    mu, w = hemisphere_quadrature(n)
    kernel = w[None, :] / (mu[:, None] + mu[None, :])
    h = np.ones(n)
    for _ in range(100):
        integral = kernel @ h
        residual = h - 1.0 - 0.5 * albedo * mu * h * integral
        if np.max(np.abs(residual)) < 1e-13:
            break
        jacobian = np.eye(n) - 0.5 * albedo * (np.diag(mu * integral) + (mu * h)[:, None] * kernel)
        h = h - np.linalg.solve(jacobian, residual)
    else:
        raise RuntimeError("H-function iteration did not converge")
    return 1.0 / (1.0 - 0.5 * albedo * np.sum(w * h / (1.0 + mu)))


# --- limits and conservation -------------------------------------------------------


@pytest.mark.parametrize("g", [-0.9, 0.0, 0.9])
def test_no_scattering_reflects_nothing_and_transmits_only_the_beam(g):
    tau = np.array([0.01, 1.0, 20.0])
    result = slab_adding_doubling(_slabs(0.0, tau, g))
    assert isinstance(result, AddingDoublingResult)
    assert isinstance(result, ReflectanceTransmittance)
    np.testing.assert_array_equal(result.reflectance, 0.0)
    np.testing.assert_allclose(result.transmittance, 0.0, atol=1e-12)
    np.testing.assert_allclose(result.unscattered_transmittance, np.exp(-tau), rtol=1e-15)
    np.testing.assert_allclose(result.absorptance, 1.0 - np.exp(-tau), atol=1e-12)


@pytest.mark.parametrize("tau", [0.01, 1.0, 20.0])
def test_iadpython_ut1_includes_the_unscattered_beam(tau):
    """Measured, not assumed: with omega = 0, UR1 = 0 and UT1 = exp(-tau)."""
    ur1, ut1, _, _ = iadpython.Sample(a=0.0, b=tau, g=0.5, quad_pts=16).rt()
    assert ur1 == 0.0
    assert ut1 == pytest.approx(math.exp(-tau), abs=1e-6)
    assert ut1 > 0.5 * math.exp(-tau)


def test_agrees_with_plain_iadpython_where_its_quadrature_is_accurate():
    """16 points, g >= 0: iadpython's own rule and delta-M are ours; same UR1 and UT1."""
    albedo, tau, g = _grid([0.5, 0.99], [0.1, 2.0, 15.0], [0.0, 0.6, 0.9])
    ours = slab_adding_doubling(_slabs(albedo, tau, g), quad_pts=16)
    for i in range(albedo.size):
        ur1, ut1, _, _ = iadpython.Sample(a=albedo[i], b=tau[i], g=g[i], quad_pts=16).rt()
        # the direct-beam correction differs by up to 5e-7 at 16 points
        assert ours.reflectance[i] == pytest.approx(ur1, abs=1e-9)
        assert ours.total_transmittance[i] == pytest.approx(ut1, abs=1e-6)


@pytest.mark.parametrize("g", [-0.9, -0.5, 0.0, 0.5, 0.9, 0.99])
def test_energy_is_conserved_without_absorption(g):
    tau = np.array([0.01, 1.0, 20.0])
    result = slab_adding_doubling(_slabs(1.0, tau, g))
    total = result.reflectance + result.transmittance + result.unscattered_transmittance
    np.testing.assert_allclose(total, 1.0, atol=1e-6)
    assert np.all(result.reflectance > 0) and np.all(result.transmittance > 0)


def test_absorbing_slabs_absorb_a_fraction_between_zero_and_one():
    albedo, tau, g = _grid([0.3, 0.9], [0.5, 5.0], [-0.5, 0.7])
    result = slab_adding_doubling(_slabs(albedo, tau, g))
    assert np.all((result.absorptance > 0) & (result.absorptance < 1))
    assert np.all(result.reflectance > 0) and np.all(result.transmittance > 0)


def test_empty_slab_does_nothing():
    result = slab_adding_doubling(LeafParams(sigma_a=0.0, sigma_s=0.0, g=0.5))
    assert result.reflectance[0] == 0.0 and result.transmittance[0] == 0.0
    assert result.unscattered_transmittance[0] == 1.0


# --- single scattering ------------------------------------------------------------

_SS_TAUS = [0.01, 0.1, 1.0, 20.0]
#: omega so small that higher orders are below 1e-4 of the first even at tau = 20
#: (second order of T ~ omega tau / 2 relative).
_WEAK = 1e-5


def _single_scattering_ratios(g):
    """AD / closed-form hemispherical single scattering, R and T, over _SS_TAUS."""
    result = slab_adding_doubling(_slabs(_WEAK, _SS_TAUS, g))
    exact = np.array([single_scattering_hemispherical(_WEAK, tau, g) for tau in _SS_TAUS])
    return result.reflectance / exact[:, 0], result.transmittance / exact[:, 1]


@pytest.mark.parametrize("g", [-0.5, 0.0, 0.5])
def test_weak_scattering_is_single_scattering(g):
    """Measured within 4.2e-5 relative for |g| <= 0.5."""
    r_ratio, t_ratio = _single_scattering_ratios(g)
    np.testing.assert_allclose(r_ratio, 1.0, atol=1e-4)
    np.testing.assert_allclose(t_ratio, 1.0, atol=1e-4)


@pytest.mark.parametrize(
    "g, r_rtol, t_rtol",
    [
        # truncated series, no peak: the small forward lobe is poorly resolved
        (-0.9, 2e-3, 0.15),
        # delta-M: the small backward lobe (R ~ 2e-4 omega) is poorly resolved
        (0.9, 6e-3, 2e-4),
        (0.99, 0.15, 3e-4),
    ],
)
def test_weak_scattering_peaked_phase_functions_within_their_truncation_error(
    g, r_rtol, t_rtol
):
    """Measured: g = -0.9 R 1.2e-3, T 0.12; g = 0.9 R 4.2e-3, T 9.3e-5; g = 0.99 R 0.096, T 1.8e-4.

    Relative to small values (the weak lobe's flux is 1e-4 to 1e-5 of omega): at
    most 3e-5 per unit albedo in absolute terms.  iadpython's forward peak for
    g < 0 made T at g = -0.9 21% high.
    """
    r_ratio, t_ratio = _single_scattering_ratios(g)
    np.testing.assert_allclose(r_ratio, 1.0, atol=r_rtol)
    np.testing.assert_allclose(t_ratio, 1.0, atol=t_rtol)


@pytest.mark.parametrize("g", [0.0, 0.5, 0.9])
def test_thin_slab_tends_to_single_scattering_at_high_albedo(g):
    """omega = 0.9: second order adds ~ omega tau ln(1/tau), so the ratio falls to 1.

    Measured ratio at tau = 0.01 is 1.03-1.04 (multiple scattering, not error);
    at tau = 1e-3 within 6e-3, and the excess shrinks more than 4x per decade.
    """
    albedo = 0.9
    taus = [1e-3, 1e-2]
    result = slab_adding_doubling(_slabs(albedo, taus, g))
    excess = []
    for i, tau in enumerate(taus):
        r, t = single_scattering_hemispherical(albedo, tau, g)
        excess.append((result.reflectance[i] / r - 1.0, result.transmittance[i] / t - 1.0))
    thin, thicker = np.array(excess)
    assert np.all(thin > -1e-3) and np.all(thicker > 0)
    assert np.all(np.abs(thin) < 6e-3)
    assert np.all(thin < thicker / 4)


# --- exact multiple-scattering results -------------------------------------------


def test_h_function_solver_reproduces_chandrasekhars_table():
    assert chandrasekhar_h1(1.0) == pytest.approx(H1_CONSERVATIVE, abs=2e-5)


@pytest.mark.parametrize("albedo", [0.5, 0.9])
def test_semi_infinite_isotropic_slab_matches_the_h_function(albedo):
    """tau = 20 is semi-infinite here: the finite-thickness term is ~exp(-20)."""
    h1 = chandrasekhar_h1(albedo)
    params = _slabs(albedo, 20.0, 0.0)
    flux = slab_adding_doubling(params)
    assert flux.reflectance[0] == pytest.approx(1.0 - h1 * math.sqrt(1.0 - albedo), abs=1e-6)
    nadir = slab_nadir_adding_doubling(params)
    assert nadir.reflectance[0] == pytest.approx(albedo * h1**2 / 8.0, abs=1e-6)


def test_thick_conservative_isotropic_slab_follows_the_diffusion_asymptote():
    taus = np.array([1.0, 5.0, 10.0, 20.0])
    result = slab_adding_doubling(_slabs(1.0, taus, 0.0))
    expected = math.sqrt(3.0) * H1_CONSERVATIVE / (3.0 * (20.0 + 2.0 * HOPF_Q0))
    assert result.total_transmittance[-1] == pytest.approx(expected, abs=1e-6)
    assert np.all(np.diff(result.reflectance) > 0)  # R -> 1 as tau grows
    assert result.reflectance[-1] > 0.92


# --- convergence, batching, arguments -----------------------------------------------


def test_default_quadrature_is_converged_for_peaked_phase_functions():
    albedo, tau, g = _grid([0.9, 1.0], [1.0, 20.0], [-0.9, 0.9, 0.99])
    params = _slabs(albedo, tau, g)
    default = slab_adding_doubling(params)
    doubled = slab_adding_doubling(params, quad_pts=2 * default.quad_pts)
    np.testing.assert_allclose(default.reflectance, doubled.reflectance, atol=1e-4)
    np.testing.assert_allclose(default.transmittance, doubled.transmittance, atol=1e-4)


def test_a_batch_gives_what_each_slab_gives_alone():
    rng = np.random.default_rng(7)
    params = LeafParams(
        sigma_a=rng.uniform(0, 2, 6), sigma_s=rng.uniform(0, 8, 6), g=[0.8, -0.4, 0.8, 0.0, -0.4, 0.3]
    )
    batch = slab_adding_doubling(params)
    for i in range(len(params)):
        alone = slab_adding_doubling(params[i])
        assert batch.reflectance[i] == pytest.approx(alone.reflectance[0], rel=1e-12)
        assert batch.transmittance[i] == pytest.approx(alone.transmittance[0], rel=1e-12)


@pytest.mark.parametrize("bad", [1, MAX_QUAD_PTS + 1, 16.5, True])
def test_quadrature_size_is_checked(bad):
    with pytest.raises(ValueError):
        slab_adding_doubling(LeafParams(sigma_a=1.0, sigma_s=1.0), quad_pts=bad)


def test_blas_runs_on_one_thread_inside_the_solver_and_is_restored_after():
    controls = _openblas_thread_controls()
    if not controls:
        pytest.skip("no OpenBLAS loaded in this process (another BLAS runs as configured)")
    before = [get() for get, _ in controls]
    with single_threaded_blas():
        assert [get() for get, _ in controls] == [1] * len(controls)
    assert [get() for get, _ in controls] == before


# --- nadir --------------------------------------------------------------------------


@pytest.mark.parametrize("g", [-0.5, 0.0, 0.5])
def test_weak_scattering_nadir_is_the_closed_form(g):
    params = _slabs(1e-4, [0.01, 0.1, 1.0], g)
    nadir = slab_nadir_adding_doubling(params)
    exact = slab_single_scattering(params)
    np.testing.assert_allclose(nadir.reflectance, exact.reflectance, rtol=1e-3)
    np.testing.assert_allclose(nadir.transmittance, exact.transmittance, rtol=1e-3)


@pytest.mark.parametrize("g", [0.0, 0.5])
def test_multiple_scattering_adds_to_the_nadir_radiance(g):
    params = _slabs(0.9, [0.1, 1.0, 5.0], g)
    nadir = slab_nadir_adding_doubling(params)
    once = slab_single_scattering(params)
    assert np.all(nadir.reflectance > once.reflectance)
    assert np.all(nadir.transmittance > once.transmittance)


@pytest.mark.parametrize("g", [-0.9, 0.9])
def test_nadir_is_refused_where_the_truncated_phase_function_is_wrong(g):
    """At |g| = 0.9 the nadir radiance is not converged: NaN, not a number."""
    params = _slabs([1e-4, 0.9], 1.0, g)
    nadir = slab_nadir_adding_doubling(params)
    assert np.all(np.isnan(nadir.transmittance))
    if g > 0:
        assert np.all(np.isnan(nadir.reflectance))
    assert np.all(np.isfinite(nadir.transmittance_change))


def test_index_matched_fluxes_agree_with_the_oracle():
    from harness.physics.adding_doubling import index_matched_fluxes, slab_adding_doubling
    from harness.model.params import LeafParams

    tau = np.array([0.3, 2.0, 8.0])
    albedo = np.array([0.5, 0.9, 0.99])
    fluxes = index_matched_fluxes(0.5, tau, albedo)
    oracle = slab_adding_doubling(LeafParams(sigma_a=tau * (1 - albedo), sigma_s=tau * albedo, g=0.5))
    np.testing.assert_allclose(fluxes[:, 0], oracle.reflectance, atol=1e-6)
    np.testing.assert_allclose(fluxes[:, 1], oracle.transmittance + np.exp(-tau), atol=1e-4)
    assert np.all((fluxes[:, 2:] > 0) & (fluxes[:, 2:] < 1))
    assert index_matched_fluxes(0.5, [0.0], [0.5]).tolist() == [[0.0, 1.0, 0.0, 1.0]]


@pytest.mark.parametrize("g, tau, albedo", [(0.3, 2.0, 0.9), (0.85, 3.0, 0.99), (-0.4, 0.5, 0.5)])
def test_a_slab_cut_into_layers_is_the_slab(g, tau, albedo):
    # the matrix adding of the layers is exact: two or three cuts of one slab give its fluxes, to
    # the doubling's starting-layer error (3e-8 at 32 points, module docstring; 3.9e-9 seen here)
    whole = index_matched_fluxes(g, [tau], [albedo])[0, :2]
    halves = stacked_slabs_fluxes(g, [[tau / 2, tau / 2]], [[albedo, albedo]])[0]
    thirds = stacked_slabs_fluxes(g, [[tau / 3, tau / 6, tau / 2]], [[albedo] * 3])[0]
    np.testing.assert_allclose(halves, whole, rtol=0, atol=3e-8)
    np.testing.assert_allclose(thirds, whole, rtol=0, atol=3e-8)


def test_stacked_slabs_conserve_energy_and_depend_on_the_order():
    conservative = stacked_slabs_fluxes(0.7, [[0.8, 4.0]], [[1.0, 1.0]])[0]
    assert conservative.sum() == pytest.approx(1.0, abs=1e-6)
    thin_on_top, thick_on_top = stacked_slabs_fluxes(0.5, [[0.5, 3.0], [3.0, 0.5]], [[0.2, 0.99], [0.99, 0.2]])
    assert thick_on_top[0] > 2 * thin_on_top[0]  # the bright layer on the lit side reflects more
    with pytest.raises(ValueError, match="tau > 0"):
        stacked_slabs_fluxes(0.5, [[0.0, 1.0]], [[0.5, 0.5]])
