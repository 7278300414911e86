"""The loop's runner: which measured points are fitted, at any sampling of the spectrum."""

import numpy as np
import pytest

from harness.loop.effects import simulate
from harness.loop.runner import LeafInput, LoopConfig, analyse_leaf, select_wavelengths
from harness.model.biochemistry import LeafBiochemistry

FIVE = LoopConfig(step_nm=5.0, engine="adding-doubling", anchor=False, calibrated_retrieval=False)


@pytest.mark.parametrize("step", [1.0, 5.0, 10.0])
def test_a_spectrum_on_the_grid_gives_its_points_on_the_nodes(step):
    wl = np.arange(400.0, 2451.0, step)
    chosen = wl[select_wavelengths(wl, FIVE)]
    on_nodes = wl[np.abs((wl - 400.0) / 5.0 - np.rint((wl - 400.0) / 5.0)) < 1e-6]
    np.testing.assert_array_equal(chosen, on_nodes)


def test_another_step_gives_about_one_point_per_node():
    wl = np.arange(400.0, 2451.0, 2.0)  # 405 is not measured: 404 stands in (the lower of 404, 406)
    chosen = wl[select_wavelengths(wl, FIVE)]
    assert chosen.size == 411 and chosen[:4].tolist() == [400.0, 404.0, 410.0, 414.0]
    three = np.arange(400.0, 2451.0, 3.0)
    assert select_wavelengths(three, FIVE).sum() == 411  # not only the multiples of 15 nm


def test_irregular_pixels_and_gaps_and_missing_values():
    wl = 400.3 + 1.37 * np.arange(1490)
    valid = np.ones(wl.size, dtype=bool)
    valid[100:200] = False  # NaN R or T there: the neighbours stand in where they are close enough
    chosen = select_wavelengths(wl, FIVE, valid=valid)
    assert not chosen[~valid].any()
    picked = wl[chosen]
    assert np.all(np.diff(picked) > 0) and 380 < picked.size <= 411
    gap = wl[[99, 200]]
    assert not np.any((picked > gap[0] + 2.5) & (picked < gap[1] - 2.5))  # nothing invented in the gap
    nodes = 400.0 + 5.0 * np.arange(411)
    assert np.abs(picked[:, None] - nodes[None, :]).min(axis=1).max() <= 2.5


def test_an_irregularly_sampled_leaf_goes_through_the_loop_and_its_anchor():
    wl = 400.3 + 1.37 * np.arange(1490)
    wl = wl[wl <= 2450]
    sim = simulate(LeafBiochemistry(), wl, ("multiple_scattering", "sphere_detection", "surface"))
    rng = np.random.default_rng(0)
    leaf = LeafInput("pixels", wl, sim.reflectance + rng.normal(0, 0.001, wl.size),
                     sim.transmittance + rng.normal(0, 0.001, wl.size))
    result = analyse_leaf(leaf, LoopConfig(engine="adding-doubling", candidates=("surface",)))
    assert result.wavelength_nm.size > 380
    assert result.loop.added == ("surface",) and result.loop.verdict.label == "explained within noise"
    assert result.anchor_note == "ok" and np.isfinite(result.anchor.rmse_r)


def test_the_prospect_anchor_recovers_a_prospect_leaf_seen_at_other_wavelengths():
    import prosail

    from harness.fit.prospect_anchor import invert_prospect

    grid, r, t = prosail.run_prospect(1.7, 52.0, 9.0, 0.0, 0.011, 0.006, ant=1.0, prospect_version="D")
    wl = 400.3 + 1.37 * np.arange(1490)
    wl = wl[wl <= 2450]
    fit = invert_prospect(wl, np.interp(wl, grid, r), np.interp(wl, grid, t))
    assert fit.rmse_r < 1e-4 and fit.rmse_t < 1e-4
    assert fit.values["cab"] == pytest.approx(52.0, rel=0.01) and fit.values["cw"] == pytest.approx(0.011, rel=0.01)


def test_prospect_between_whole_nanometres_is_interpolated():
    from harness.fit.prospect_anchor import START, prospect_rt

    whole = np.arange(500.0, 511.0)
    r, t = prospect_rt(START, whole)
    half_r, half_t = prospect_rt(START, whole[:-1] + 0.5)
    np.testing.assert_allclose(half_r, (r[:-1] + r[1:]) / 2, rtol=1e-12)
    np.testing.assert_allclose(half_t, (t[:-1] + t[1:]) / 2, rtol=1e-12)


def test_a_leaf_in_micrometres_is_refused_with_the_hint():
    wl = np.arange(0.4, 2.45, 0.005)
    leaf = LeafInput("um", wl, np.full(wl.size, 0.3), np.full(wl.size, 0.3))
    with pytest.raises(ValueError, match="if the file is in micrometres"):
        analyse_leaf(leaf, FIVE)


def test_the_free_g_base_also_fits_the_coefficient_calibration():
    from harness.loop.runner import base_effects

    assert base_effects("fixed-g") == ("multiple_scattering", "sphere_detection")
    assert base_effects("free-g") == ("multiple_scattering", "sphere_detection", "coefficient_blend")
    assert base_effects("free-g", baseline=True) == ("sphere_detection", "coefficient_blend")
    with pytest.raises(ValueError, match="model"):
        base_effects("free")


def test_loop_engine_names_its_model_and_refuses_unknown_names():
    from harness.loop.runner import loop_engine

    assert loop_engine("adding-doubling", "free-g") is None  # simulate's own tables
    with pytest.raises(TypeError):
        loop_engine("povray")  # the model is not guessed: it must match the run's LoopConfig
    with pytest.raises(ValueError, match="engine must be one of"):
        loop_engine("cycles", "free-g")
    with pytest.raises(ValueError, match="model must be one of"):
        loop_engine("adding-doubling", "g-free")
