"""Slabs with exact dielectric faces (harness.physics.dielectric_slab) and their effect."""

import numpy as np
import pytest

from harness.loop.effects import EFFECTS, compatible, simulate
from harness.model.biochemistry import LeafBiochemistry
from harness.physics.adding_doubling import slab_adding_doubling
from harness.model.params import LeafParams
from harness.physics.plate import normal_fresnel_reflectance
from harness.physics.dielectric_slab import (
    INDEX_RANGE,
    TABLE_TOLERANCE,
    DielectricSlabTable,
    dielectric_slab,
    unscattered_transmittance,
)


def test_normal_fresnel_reflectance_of_glass():
    assert normal_fresnel_reflectance(1.5) == pytest.approx(0.04)
    assert normal_fresnel_reflectance(1.0) == 0.0


@pytest.mark.parametrize("tau", [0.05, 1.0, 3.0])
@pytest.mark.parametrize("n", [1.0, 1.18, 1.5])
def test_unscattered_beam_is_iadpythons_non_scattering_slab(tau, n):
    # measured: iadpython's UT1 at albedo 0 differs from the closed form by at most 4.6e-7
    faces = dielectric_slab(tau, 0.0, 0.5, n)
    assert faces.transmittance[0] == pytest.approx(faces.unscattered_transmittance[0], abs=2e-6)
    assert faces.reflectance[0] >= normal_fresnel_reflectance(n) - 1e-9


def test_index_one_is_the_index_matched_slab():
    # n = 1: no faces; iadpython's stock quadrature against the project's corrected one,
    # measured within 3e-4 here
    tau, albedo = np.array([0.5, 2.0, 8.0]), np.array([0.5, 0.9, 0.99])
    faces = dielectric_slab(tau, albedo, 0.5, 1.0)
    matched = slab_adding_doubling(LeafParams(tau * (1 - albedo), tau * albedo, 0.5))
    np.testing.assert_allclose(faces.reflectance, matched.reflectance, atol=5e-4)
    np.testing.assert_allclose(faces.transmittance, matched.total_transmittance, atol=5e-4)


def test_faces_reflect_the_dark_slab_and_trap_the_bright_one():
    tau, albedo = np.full(5, 2.0), np.linspace(0.0, 1.0, 5)
    bare = dielectric_slab(tau, albedo, 0.5, 1.0)
    faced = dielectric_slab(tau, albedo, 0.5, 1.45)
    # a dark slab: the specular reflection dominates; a bright one: light reflected back
    # inside beyond the critical angle leaves less of it on the lit side
    assert faced.reflectance[0] > bare.reflectance[0] + 0.03
    assert faced.reflectance[3] < bare.reflectance[3]
    # conservative slab: nothing absorbed
    assert faced.reflectance[-1] + faced.transmittance[-1] == pytest.approx(1.0, abs=1e-4)


@pytest.fixture(scope="module")
def table():
    return DielectricSlabTable()


def test_table_against_the_exact_solver(table):
    # a different draw from the one that measured the budget (module docstring)
    rng = np.random.default_rng(11)
    tau = np.exp(rng.uniform(np.log(0.05), np.log(20.0), 40))
    albedo = np.minimum(1.0 - rng.uniform(0.0, 1.0, 40) ** 2, 0.999)
    n = rng.uniform(1.15, 1.75, 40)
    got = table(tau, albedo, 0.5, n)
    exact = [dielectric_slab(a, b, 0.5, c) for a, b, c in zip(tau, albedo, n)]
    np.testing.assert_allclose(got.reflectance, [e.reflectance[0] for e in exact], atol=TABLE_TOLERANCE)
    np.testing.assert_allclose(got.transmittance, [e.transmittance[0] for e in exact], atol=TABLE_TOLERANCE)


@pytest.mark.slow
def test_table_between_asymmetry_nodes(table):
    # g between nodes: the 4-point Lagrange rule of harness.physics.asymmetry_interpolation
    # (1.6e-4 for index-matched slabs) on top of the table's own error
    tau, albedo, n = np.array([0.3, 2.0, 10.0]), np.array([0.6, 0.95, 0.995]), np.array([1.3, 1.45, 1.6])
    got = table(tau, albedo, 0.65, n)
    exact = [dielectric_slab(a, b, 0.65, c) for a, b, c in zip(tau, albedo, n)]
    np.testing.assert_allclose(got.reflectance, [e.reflectance[0] for e in exact], atol=TABLE_TOLERANCE + 2e-4)
    np.testing.assert_allclose(got.transmittance, [e.transmittance[0] for e in exact], atol=TABLE_TOLERANCE + 2e-4)


def test_index_outside_the_table_is_clipped_to_its_range(table):
    low = table(1.0, 0.9, 0.5, INDEX_RANGE[0])
    assert table(1.0, 0.9, 0.5, 1.0).reflectance == pytest.approx(low.reflectance)


@pytest.mark.parametrize("bad", [dict(tau=-1.0), dict(albedo=1.5), dict(g=1.0), dict(n=0.9), dict(n=np.nan)])
def test_bad_slabs_are_refused(bad):
    args = dict(tau=1.0, albedo=0.5, g=0.5, n=1.4) | bad
    with pytest.raises(ValueError):
        dielectric_slab(args["tau"], args["albedo"], args["g"], args["n"])


def test_table_refuses_g_beyond_its_nodes(table):
    with pytest.raises(ValueError, match="outside the tabulated range"):
        table(1.0, 0.5, 0.97, 1.4)


# ------------------------------------------------------------------ the effect


def test_faces_effect_matches_the_exact_solver_on_a_leaf():
    leaf = LeafBiochemistry()
    wl = np.array([550.0, 800.0, 1650.0])
    sim = simulate(leaf, wl, ("multiple_scattering", "sphere_detection", "dielectric_faces"),
                   {"dielectric_faces.dispersion": 0.0, "dielectric_faces.index_shift": 0.03})
    from harness.model.biochemistry import optical_depths
    from harness.model.prospect_coefficients import read_prospect_d

    table = read_prospect_d()
    tau_a, tau_s = optical_depths(leaf, table.at(wl))
    n_800 = float(np.interp(800.0, table.wavelength_nm, table.refractive_index))
    exact = [dielectric_slab(a + s, s / (a + s), leaf.g, n_800 + 0.03) for a, s in zip(tau_a, tau_s)]
    np.testing.assert_allclose(sim.reflectance, [e.reflectance[0] for e in exact], atol=TABLE_TOLERANCE)
    np.testing.assert_allclose(sim.transmittance, [e.transmittance[0] for e in exact], atol=TABLE_TOLERANCE)


def test_faces_without_the_sphere_leave_out_the_beam():
    leaf, wl = LeafBiochemistry(), np.array([800.0])
    effects = ("multiple_scattering", "dielectric_faces")
    sphere = simulate(leaf, wl, effects + ("sphere_detection",))
    assert simulate(leaf, wl, effects).transmittance[0] < sphere.transmittance[0]


def test_faces_exclude_the_plate_interfaces_and_two_layers():
    assert "dielectric_faces" in EFFECTS
    assert not compatible(("dielectric_faces", "surface"))
    assert not compatible(("dielectric_faces", "two_layer"))
    assert compatible(("dielectric_faces", "bandpass"))
    with pytest.raises(ValueError, match="cannot be on together"):
        simulate(LeafBiochemistry(), [800.0], ("multiple_scattering", "surface", "dielectric_faces"))


def test_faces_need_multiple_scattering_and_adding_doubling():
    with pytest.raises(ValueError, match="multiple_scattering"):
        simulate(LeafBiochemistry(), [800.0], ("dielectric_faces",))
    with pytest.raises(ValueError, match="adding-doubling"):
        simulate(LeafBiochemistry(), [800.0], ("multiple_scattering", "dielectric_faces"),
                 engine=lambda params: None)


# ------------------------------------------------------------------ in the loop


def test_free_g_loop_offers_the_exact_faces_with_adding_doubling_only():
    from harness.loop.runner import LoopConfig

    assert "dielectric_faces" in LoopConfig(model="free-g", engine="adding-doubling").candidates
    assert "dielectric_faces" not in LoopConfig(model="free-g", engine="povray").candidates
    assert "dielectric_faces" not in LoopConfig(model="fixed-g", engine="adding-doubling").candidates
    with pytest.raises(ValueError, match="adding-doubling"):
        LoopConfig(model="free-g", engine="povray", candidates=("dielectric_faces",))


def test_faces_count_as_the_surface_answer_in_the_scoring():
    from harness.loop.generalisation import FACE_EFFECTS, PHYSICAL_EFFECTS

    assert set(FACE_EFFECTS) == {"surface", "dielectric_faces"}
    assert "dielectric_faces" in PHYSICAL_EFFECTS


@pytest.mark.slow
def test_an_independent_leaf_with_faces_is_fitted_to_its_noise():
    # iadpython (32 points, not the table) with n = 1.45 faces, noise-free: PROSPECT's plate
    # interfaces leave RMSE 0.0033 R, 0.0030 T (scripts/boundary_diagnosis.py); the exact
    # faces, index and g fitted, left <= 1e-4 on two seeds
    from harness.loop.closed_loop import fit_leaf
    from harness.model.biochemistry import FREE_G
    from harness.validate.synthetic_leaves import draw_leaf, iadpython_leaf

    truth = draw_leaf("iadpython", np.random.default_rng(5))
    grid, r, t = iadpython_leaf(dict(truth, n=1.45), quad_pts=32)[:3]
    wl = np.arange(400.0, 2451.0, 10.0)
    fit = fit_leaf(wl, np.interp(wl, grid, r), np.interp(wl, grid, t),
                   ("multiple_scattering", "sphere_detection", "dielectric_faces"), free=FREE_G)
    assert fit.rmse_r < 5e-4 and fit.rmse_t < 5e-4
    n_800 = 1.437 + fit.effect_params["dielectric_faces.index_shift"]
    assert n_800 == pytest.approx(1.45, abs=0.02)


def test_table_nodes_are_stored_and_read_back(tmp_path, monkeypatch):
    from harness.physics import dielectric_slab as module

    monkeypatch.setenv("POVLEAF_CACHE", str(tmp_path))
    calls = []
    solve = module._solve_nodes
    monkeypatch.setattr(module, "_solve_nodes", lambda *a: calls.append(a) or solve(*a))
    first = module._stored_nodes(0.3, 5, 4, 8)
    second = module._stored_nodes(0.3, 5, 4, 8)
    assert len(calls) == 1 and np.array_equal(first, second)
    (stored,) = (tmp_path / "dielectric").glob("*.npy")
    stored.write_bytes(b"not an array")  # a damaged file is solved again, not trusted
    np.testing.assert_array_equal(module._stored_nodes(0.3, 5, 4, 8), first)
    assert len(calls) == 2


def test_spline_reads_are_scipys_map_coordinates_bit_for_bit():
    """The shared stencil changes no operation of scipy's cubic B-spline read: random points
    over the reach of the padded table, whole nodes and both ends included."""
    from scipy.ndimage import map_coordinates

    from harness.physics.dielectric_slab import _spline_read, _spline_stencil

    rng = np.random.default_rng(3)
    coefficients = rng.normal(size=(38, 50, 25))
    top = np.array([34.0, 46.0, 21.0])[:, None]  # the last node each axis reaches (3 inside the last)
    coords = rng.uniform(3.0, top, (3, 3000))
    coords[:, :300] = np.round(coords[:, :300])
    coords[:, 300], coords[:, 301] = 3.0, top[:, 0]
    ours = _spline_read(coefficients, _spline_stencil(coefficients.shape, coords))
    theirs = map_coordinates(coefficients, coords, order=3, mode="mirror", prefilter=False)
    assert np.array_equal(ours.view(np.int64), theirs.view(np.int64))
