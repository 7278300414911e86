"""Exported leaf folders: self-contained scenes, plain POV-Ray renders, render-scene against the loop's chain."""

import csv
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harness.cli import main
from harness.io.exr import read_exr_rgb
from harness.loop.effects import simulate
from harness.loop.scene_render import EXAMPLE_LEAF, export_leaf, fitted_leaf_from_row, plan_bands, render_scene
from harness.model.params import LeafParams
from harness.physics.single_scattering import slab_single_scattering
from harness.physics.slab_table import AddingDoublingTable
from harness.scene.export import ExportedLeaf, ExportError, SceneBands, read_leaf_folder

LEAF, EFFECTS, PARAMS = EXAMPLE_LEAF["leaf"], EXAMPLE_LEAF["effects"], EXAMPLE_LEAF["effect_params"]
ONE_LAYER = tuple(e for e in EFFECTS if e != "two_layer")
ONE_LAYER_PARAMS = {k: v for k, v in PARAMS.items() if not k.startswith("two_layer.")}
BANDPASS = EFFECTS + ("bandpass",)
BANDPASS_PARAMS = {**PARAMS, "bandpass.fwhm_nm": 6.0, "bandpass.offset_nm": 1.5}
#: Single-scattering render tolerance of the validation grid (README, Numerical accuracy): media
#: sampling plus half-float rounding, max(5e-4, 0.5% of the value).
RENDER_ABS, RENDER_REL = 5e-4, 5e-3


def _export(folder: Path, wavelengths, effects=EFFECTS, params=PARAMS) -> Path:
    folder.mkdir()
    export_leaf(folder, "test-leaf", LEAF, effects, params, wavelengths, command="test")
    return folder


def test_folder_holds_every_file_it_includes_and_the_numbers_exactly(tmp_path):
    folder = _export(tmp_path / "leaf", [500.0, 800.0, 1200.0])
    for path in folder.glob("*.[pi][on][vc]"):
        for name in re.findall(r'#include\s+"([^"]+)"', path.read_text()):
            assert (folder / name).is_file(), f"{path.name} includes {name}, not in the folder"
    text = (folder / "bands.inc").read_text()
    exported = read_leaf_folder(folder)
    block = text.split("#declare AbsorptionDepth")[1].split("};")[0]
    numbers = [float(x) for x in re.findall(r"\{([^}]*)\}", block.split("{", 1)[1]) for x in x.split(",")]
    assert numbers == exported.bands.absorption_depth.ravel().tolist()  # repr: round-trip exact
    assert "Final_Frame=3" in (folder / "leaf.ini").read_text()
    assert exported.effects == EFFECTS and exported.effect_params == dict(sorted(PARAMS.items()))
    readme = (folder / "README.md").read_text()
    assert "plate formulas" in readme and "povray leaf.ini" in readme and "render-scene" in readme


def test_export_is_deterministic(tmp_path):
    a, b = _export(tmp_path / "a", [450.0, 900.0]), _export(tmp_path / "b", [450.0, 900.0])
    assert {p.name: p.read_bytes() for p in a.iterdir()} == {p.name: p.read_bytes() for p in b.iterdir()}


def test_bandpass_leaf_carries_the_grid_its_chain_averages(tmp_path):
    # render-scene evaluates the chain one wavelength at a time from the folder's bands; with the
    # same slab engine it equals one simulate over all wavelengths (measured: 0.0, bit for bit)
    wl = [450.0, 455.0, 700.5, 1400.0, 2495.0]
    folder = _export(tmp_path / "bp", wl, BANDPASS, BANDPASS_PARAMS)
    engine = AddingDoublingTable()
    rendered = render_scene(folder, engine=engine)
    direct = simulate(LEAF, wl, BANDPASS, BANDPASS_PARAMS, engine=engine)
    assert np.abs(rendered.reflectance - direct.reflectance).max() < 1e-12
    assert np.abs(rendered.transmittance - direct.transmittance).max() < 1e-12
    bands = read_leaf_folder(folder).bands
    assert 2495.0 in bands.wavelength_nm and 2500.0 in bands.wavelength_nm and 455.0 in bands.wavelength_nm
    assert np.all(np.diff(bands.wavelength_nm) > 0)


def _first_order_of_stack(upper: LeafParams, lower: LeafParams | None):
    """Nadir single scattering of one slab, or of two stacked ones (upper lit first)."""
    top = slab_single_scattering(upper)
    if lower is None:
        return top.reflectance, top.transmittance
    low = slab_single_scattering(lower)
    tu, tl = upper.optical_thickness, lower.optical_thickness
    return (top.reflectance + np.exp(-2 * tu) * low.reflectance,
            top.transmittance * np.exp(-tl) + np.exp(-tu) * low.transmittance)


@pytest.mark.requires_povray
@pytest.mark.parametrize("effects, params", [(EFFECTS, PARAMS), (ONE_LAYER, ONE_LAYER_PARAMS)],
                         ids=["two-layer", "one-layer"])
def test_plain_povray_renders_the_folder_without_the_harness(tmp_path, effects, params):
    folder = _export(tmp_path / "leaf", [450.0, 800.0, 1650.0], effects, params)
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(tmp_path)}  # no harness, no venv
    done = subprocess.run([shutil.which("povray") or "povray", "leaf.ini"], cwd=folder, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    bands = read_leaf_folder(folder).bands
    images = sorted(folder.glob("leaf*.exr"))
    assert len(images) == len(bands)
    pixels = np.array([read_exr_rgb(p)[0, :, 0] for p in images])
    assert np.all(pixels[:, 2] == 1.0) and np.all(pixels[:, 5] == 1.0)  # the whites
    layer = [LeafParams(bands.absorption_depth[:, k], bands.scattering_depth[:, k], bands.g)
             for k in range(bands.layers)]
    r, t = _first_order_of_stack(layer[0], layer[1] if bands.layers == 2 else None)
    np.testing.assert_array_less(np.abs(pixels[:, 0] - r), np.maximum(RENDER_ABS, RENDER_REL * r))
    np.testing.assert_array_less(np.abs(pixels[:, 1] - t), np.maximum(RENDER_ABS, RENDER_REL * t))


@pytest.mark.requires_povray
@pytest.mark.slow
def test_render_scene_agrees_with_the_loop_chain_on_povray_slabs(tmp_path):
    from harness.render.slab_table import PovraySlabModel

    wl = [450.0, 680.0, 1000.0, 1650.0]
    folder = _export(tmp_path / "leaf", wl)
    assert main(["render-scene", str(folder)]) == 0
    with (folder / "rt.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    rendered_r = np.array([float(row["R"]) for row in rows])
    rendered_t = np.array([float(row["T"]) for row in rows])
    loop = simulate(LEAF, wl, EFFECTS, PARAMS, engine=PovraySlabModel())
    # measured 0.0 in R and T: the folder's numbers are the chain's slabs, rendered by the same
    # POV-Ray scenes (the target was 0.005); 1e-9 leaves room for float rounding only
    assert np.abs(rendered_r - loop.reflectance).max() < 1e-9
    assert np.abs(rendered_t - loop.transmittance).max() < 1e-9
    # against leaf.json's model (adding-doubling tables): measured 1.25e-4 in R, 1.15e-4 in T
    # (2026-12-15); 5e-4 is four times that (the cross-validation allows POV-Ray's successive
    # orders 0.005 against adding-doubling, harness.validate.cross_validation.AD_TOLERANCE)
    model = read_leaf_folder(folder)
    assert np.abs(rendered_r - model.model_r).max() < 5e-4
    assert np.abs(rendered_t - model.model_t).max() < 5e-4


# --------------------------------------------------------------------------- bad input


def test_missing_leaf_and_bad_run_folder_are_clear_errors(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    assert main(["export", str(run), "an00"]) == 2
    assert "no leaves.csv" in capsys.readouterr().err
    (run / "leaves.csv").write_text("leaf,added,final_params\nan01,-,chlorophyll=30 g=0.5\n")
    assert main(["export", str(run), "an00"]) == 2
    assert "'an00' is not in" in capsys.readouterr().err
    assert not (run / "exports").exists()
    assert main(["export", str(run), "an01", "--wavelengths", "500", "700"]) == 0
    assert read_leaf_folder(run / "exports" / "an01").effects == ("multiple_scattering", "sphere_detection")


def test_render_scene_refuses_a_folder_that_is_not_an_export(tmp_path, capsys):
    assert main(["render-scene", str(tmp_path)]) == 2
    assert "no leaf.json" in capsys.readouterr().err
    assert main(["render-scene", str(tmp_path / "absent")]) == 2
    assert "not a directory" in capsys.readouterr().err


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["effect_parameters"].update({"surface.alpha_deg": "NaN"}), "non-finite"),
    (lambda d: d["scene"]["bands"]["absorption_depth"][0].__setitem__(0, "1; #system"), "must be numbers"),
    (lambda d: d["biochemistry"].update({"chlorophyll": -5.0}), "outside its bounds"),
    (lambda d: d["scene"]["bands"]["absorption_depth"][0].__setitem__(0, 0.123), "export the leaf again"),
    (lambda d: d.pop("scene"), "missing field"),
], ids=["nan", "text", "bounds", "edited-band", "missing"])
def test_a_damaged_leaf_json_is_refused(tmp_path, edit, message):
    folder = _export(tmp_path / "leaf", [500.0, 900.0])
    data = json.loads((folder / "leaf.json").read_text())
    edit(data)
    text = json.dumps(data).replace('"NaN"', "NaN")
    (folder / "leaf.json").write_text(text)
    with pytest.raises(ExportError, match=message):
        render_scene(folder, engine=AddingDoublingTable())


FACES = ("multiple_scattering", "sphere_detection", "dielectric_faces")
FACES_PARAMS = {"dielectric_faces.index_shift": 0.02, "dielectric_faces.dispersion": 1.0}


@pytest.mark.parametrize("extra, extra_params", [((), {}), (("bandpass",), {"bandpass.fwhm_nm": 6.0,
                                                                              "bandpass.offset_nm": 1.5})],
                         ids=["faces", "faces+bandpass"])
def test_a_leaf_with_exact_faces_exports_the_slab_its_faces_enclose(tmp_path, extra, extra_params):
    """The chain solves the exact faces itself (adding-doubling): the folder holds the slab it
    encloses, band for band the chain's optical depths, and says how to render the faces."""
    from harness.loop.effects import run_chain

    effects, params = FACES + extra, {**FACES_PARAMS, **extra_params}
    folder = _export(tmp_path / "leaf", [550.0, 1450.0], effects, params)
    exported = read_leaf_folder(folder)
    stages = [run_chain(LEAF, [w], effects, params) for w in (550.0, 1450.0)]
    grid = np.unique(np.concatenate([s.sub.wavelength_nm for s in stages]))
    assert np.array_equal(exported.bands.wavelength_nm, grid)
    assert exported.bands.layers == 1
    for s in stages:
        rows = np.searchsorted(grid, s.sub.wavelength_nm)
        # (the chain's sums over a vector of one wavelength or several agree to rounding)
        np.testing.assert_allclose(exported.bands.absorption_depth[rows, 0], s.tau_a, rtol=1e-12, atol=0)
        np.testing.assert_allclose(exported.bands.scattering_depth[rows, 0], s.tau_s, rtol=1e-12, atol=0)
    # its model is the chain's own spectrum, and plain render-scene refuses it in words
    again = simulate(LEAF, [550.0, 1450.0], effects, params)
    assert np.array_equal(exported.model_r, again.reflectance)
    readme = (folder / "README.md").read_text()
    assert "render-scene --geometry ." in readme and "rt_geometry.csv" in readme and "Fresnel" in readme
    with pytest.raises(ExportError, match="render-scene --geometry") as refused:
        render_scene(folder, engine=AddingDoublingTable())
    assert " at 0x" not in str(refused.value)


def test_a_fitted_leaf_with_exact_faces_exports_from_leaves_csv(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    with (run / "leaves.csv").open("w", newline="") as stream:
        csv.writer(stream).writerows([["leaf", "added", "final_params"], [
            "faces-leaf", "dielectric_faces", "chlorophyll=40 g=0.7 dielectric_faces.index_shift=0.03 "
            "dielectric_faces.dispersion=1.2"]])
    assert main(["export", str(run), "faces-leaf", "--wavelengths", "600", "900"]) == 0
    exported = read_leaf_folder(run / "exports" / "faces-leaf")
    assert exported.effects == FACES and exported.effect_params["dielectric_faces.dispersion"] == 1.2
    assert main(["render-scene", str(run / "exports" / "faces-leaf")]) == 2
    assert "render-scene --geometry" in capsys.readouterr().err
    assert not (run / "exports" / "faces-leaf" / "rt.csv").exists()


@pytest.mark.slow
@pytest.mark.requires_povray
def test_geometry_render_of_a_leaf_with_exact_faces_is_its_model(tmp_path):
    """The exported slab inside POV-Ray's dielectric faces, every order, against the loop's
    adding-doubling of the same slab with the same faces (leaf.json's model); about 20 s.
    Measured (2026-12-21, index 1.45-1.49) at 550, 800 and 1450 nm: |dR| <= 1.7e-4,
    |dT| <= 2.0e-4 (the model within 2e-5 of iadpython run directly); 2e-3 is the
    tolerance of the two-layer geometry render, four times the faces cross-validation's
    largest slab error (5.2e-4, results/crossval-faces)."""
    from harness.loop.scene_render import render_scene_geometry
    from harness.render.cache import RenderCache

    folder = _export(tmp_path / "leaf", [800.0, 1450.0], FACES, FACES_PARAMS)
    got = render_scene_geometry(folder, cache=RenderCache(tmp_path / "c"))
    np.testing.assert_allclose(got.reflectance, got.leaf.model_r, atol=2e-3)
    np.testing.assert_allclose(got.transmittance, got.leaf.model_t, atol=2e-3)
    assert main(["render-scene", str(folder), "--geometry", "--cache", str(tmp_path / "c")]) == 0
    with (folder / "rt_geometry.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    assert np.allclose([float(r["R"]) for r in rows], got.reflectance)


def test_non_finite_parameters_never_reach_a_scene(tmp_path):
    plan = plan_bands(LEAF, [500.0], EFFECTS, PARAMS)
    with pytest.raises(ExportError, match="finite"):
        ExportedLeaf("x", LEAF, EFFECTS, {**PARAMS, "surface.alpha_deg": float("inf")}, [500.0], plan.bands)
    with pytest.raises(ExportError, match="finite"):
        SceneBands([500.0], [[np.nan, 0.1]], [[1.0, 1.0]], 0.5)
    with pytest.raises(ExportError, match="name=number"):
        fitted_leaf_from_row({"leaf": "a", "added": "-", "final_params": "chlorophyll=nan g=0.5"})


def test_a_row_of_the_free_g_model_keeps_its_coefficient_blend():
    # the free-g base fits coefficient_blend at every stage: the row holds its weight, not its name
    row = {"leaf": "a", "added": "surface", "final_params":
           "chlorophyll=40 g=0.7 coefficient_blend.prospect5_weight=0.9 surface.alpha_deg=40 surface.n_scale=1.02"}
    _, leaf, effects, params = fitted_leaf_from_row(row)
    assert effects == ("multiple_scattering", "sphere_detection", "coefficient_blend", "surface")
    assert params["coefficient_blend.prospect5_weight"] == 0.9 and leaf.g == 0.7
    with pytest.raises(ExportError, match="unknown effects"):
        fitted_leaf_from_row({**row, "final_params": "g=0.7 lens.focus=2"})
    with pytest.raises(ExportError, match="multiple_scattering"):
        plan_bands(LEAF, [500.0], ("sphere_detection",))


def _small_loop_run(tmp_path, *options) -> Path:
    """A quick loop run on one CSV leaf (20 nm, surface only, no anchor); its run folder."""
    from test_loop_cli import _leaf_csv

    spectra = _leaf_csv(tmp_path / "leaf.csv")
    results = tmp_path / "results"
    assert main(["loop", str(spectra), "--step", "20", "--cv-blocks", "3", "--candidates", "surface",
                 "--no-anchor", "--engine", "adding-doubling", *options, "--results", str(results)]) == 0
    return results / "loop-leaf"


def test_the_loop_report_exports_the_leaves_it_names(tmp_path):
    run = _small_loop_run(tmp_path)
    assert "[leaf](exports/leaf/README.md)" in (run / "report.md").read_text()
    exported = read_leaf_folder(run / "exports" / "leaf")
    assert exported.command.startswith("python -m harness loop")
    # the leaf.json model is the loop's own spectrum at the exported wavelengths (400-2400 every 100 nm,
    # all on the run's 20 nm grid): the same simulate, the same engine, bit for bit
    with (run / "leaves.csv").open() as stream:
        row = next(csv.DictReader(stream))
    leaf_id, leaf, effects, params = fitted_leaf_from_row(row)
    assert leaf_id == "leaf" and effects == exported.effects
    again = simulate(exported.biochemistry, exported.wavelength_nm, exported.effects, exported.effect_params)
    assert np.array_equal(again.reflectance, exported.model_r)
    # leaves.csv rounds the parameters (6 and 4 decimals); an export from it models nearly the same
    # leaf (measured: 2.0e-6 in R, 2.8e-6 in T; 2e-5 is ten times that)
    rounded = simulate(leaf, exported.wavelength_nm, effects, params)
    assert np.abs(rounded.reflectance - exported.model_r).max() < 2e-5
    assert np.abs(rounded.transmittance - exported.model_t).max() < 2e-5
    assert main(["export", str(run), "leaf"]) == 0  # the report's folder has a manifest: replaced
    assert "leaves.csv" in read_leaf_folder(run / "exports" / "leaf").source


def test_the_loop_report_exports_a_free_g_leaf_with_its_coefficient_blend(tmp_path):
    # the free-g base fits coefficient_blend (its parameter name holds a digit): the report's
    # export keeps it, and the folder's model is the loop's own spectrum bit for bit
    run = _small_loop_run(tmp_path, "--no-calibrated-retrieval", "--model", "free-g")
    exported = read_leaf_folder(run / "exports" / "leaf")
    assert "coefficient_blend" in exported.effects
    assert "coefficient_blend.prospect5_weight" in exported.effect_params
    again = simulate(exported.biochemistry, exported.wavelength_nm, exported.effects, exported.effect_params)
    assert np.array_equal(again.reflectance, exported.model_r)
    assert np.array_equal(again.transmittance, exported.model_t)


def test_a_leaf_that_cannot_be_exported_loses_no_fit(tmp_path, monkeypatch):
    # a fault in writing an export comes after every fit of the run: the run keeps its tables,
    # and the report says which leaf was not exported and why
    import harness.report.export as report_export

    def refuse(*args, **kwargs):
        raise ExportError("injected refusal")

    monkeypatch.setattr(report_export, "write_export", refuse)
    run = _small_loop_run(tmp_path)
    assert "not exported: injected refusal" in (run / "report.md").read_text()
    assert (run / "leaves.csv").is_file() and not (run / "exports" / "leaf").exists()


# --------------------------------------------------------------------------- faces and layers as geometry


@pytest.mark.requires_povray
def test_geometry_render_of_a_two_layer_leaf_is_the_exact_stack(tmp_path):
    """``render_scene_geometry``: the folder's two layers rendered as one POV-Ray slab of two
    layers, against adding-doubling's matrix adding of the same layers (about 8 s).
    Measured (2026-12-21) at 800 and 1200 nm: |dR| <= 5.8e-4, |dT| <= 5.6e-4, both low; the
    loop's diffuse adding in leaf.json: R +0.0100, T -0.0099."""
    from harness.loop.scene_render import render_scene_geometry
    from harness.physics.adding_doubling import stacked_slabs_fluxes
    from harness.render.cache import RenderCache

    effects = ("multiple_scattering", "sphere_detection", "two_layer")
    params = {k: v for k, v in PARAMS.items() if k.startswith("two_layer.")}
    folder = _export(tmp_path / "leaf", [800.0, 1200.0], effects, params)
    got = render_scene_geometry(folder, cache=RenderCache(tmp_path / "c"))
    bands = read_leaf_folder(folder).bands
    tau = bands.absorption_depth + bands.scattering_depth
    exact_r, exact_t = stacked_slabs_fluxes(LEAF.g, tau, bands.scattering_depth / tau).T
    np.testing.assert_allclose(got.reflectance, exact_r, atol=2e-3)
    np.testing.assert_allclose(got.transmittance, exact_t, atol=2e-3)
    # the loop's diffuse adding of the same layers, in leaf.json, is further off
    assert np.abs(got.reflectance - got.leaf.model_r).max() > 2 * np.abs(got.reflectance - exact_r).max()


def test_geometry_render_refuses_effects_it_cannot_draw(tmp_path, capsys):
    folder = _export(tmp_path / "leaf", [800.0], ("multiple_scattering", "surface"), {"surface.alpha_deg": 40.0})
    assert main(["render-scene", str(folder), "--geometry"]) == 2  # no integrating sphere
    assert "needs sphere_detection" in capsys.readouterr().err
    assert not (folder / "rt_geometry.csv").exists()
