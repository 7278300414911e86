"""``python -m harness loop`` on a small CSV leaf: the report, its files, and bad input."""

import json

import numpy as np
import pytest

from harness.model.biochemistry import LeafBiochemistry
from harness.cli import main
from harness.loop.effects import simulate

EXPECTED = {"report.md", "manifest.json", "before_after.csv", "effects.csv", "steps.csv", "leaves.csv",
            "residuals.png", "residual_quantiles.csv", "index.html", "exports"}


def _leaf_csv(path, step_nm=20.0):
    """A leaf simulated with the surface effect on (undeclared to the loop), small white noise."""
    wl = np.arange(400.0, 2441.0, step_nm)
    leaf = LeafBiochemistry(chlorophyll=45, carotenoids=9, anthocyanins=0.5, water=0.013, dry_matter=0.005,
                            scattering=2.8, scattering_exponent=0.3)
    sim = simulate(leaf, wl, ("multiple_scattering", "sphere_detection", "surface"), {"surface.alpha_deg": 40.0})
    rng = np.random.default_rng(5)
    r = np.clip(sim.reflectance + rng.normal(0, 0.002, wl.size), 0.0, 1.0)
    t = np.clip(sim.transmittance + rng.normal(0, 0.002, wl.size), 0.0, 1.0)
    lines = ["wavelength_nm,reflectance,transmittance"] + [f"{a:g},{b:.6f},{c:.6f}" for a, b, c in zip(wl, r, t)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_loop_on_a_csv_leaf_writes_the_report(tmp_path, capsys):
    spectra = _leaf_csv(tmp_path / "leaf.csv")
    results = tmp_path / "results"
    argv = ["loop", str(spectra), "--step", "20", "--cv-blocks", "3", "--candidates", "surface", "two_layer",
            "--results", str(results)]
    assert main(argv) == 0
    folder = results / "loop-leaf"
    assert {p.name for p in folder.iterdir()} == EXPECTED
    assert [p.name for p in results.iterdir()] == ["loop-leaf"]  # no staging left behind
    report = (folder / "report.md").read_text()
    assert "surface: 1" in report  # the chosen effect, named in the report
    assert "delta-BIC" in report and "PROSPECT-D" in report
    assert "python -m harness loop" in report
    steps = (folder / "steps.csv").read_text().splitlines()
    assert any(",surface," in line and line.split(",")[8] == "yes" for line in steps[1:])
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["rerun"].startswith("python -m harness loop")
    assert manifest["leaves"] == ["leaf"]
    header = (folder / "before_after.csv").read_text().splitlines()[0]
    assert "rmse_R_VIS" in header and "rmse_T_SWIR" in header
    # the defaults: the model and engine the independent-engine suite validates, recorded in the manifest
    assert manifest["loop_config"]["model"] == "free-g" and manifest["loop_config"]["engine"] == "adding-doubling"
    assert "fixed-g model" not in capsys.readouterr().err


def test_loop_with_fixed_g_on_spectra_files_names_the_model_that_holds_elsewhere(tmp_path, capsys):
    spectra = _leaf_csv(tmp_path / "leaf.csv")
    argv = ["loop", str(spectra), "--model", "fixed-g", "--step", "20", "--cv-blocks", "0", "--candidates",
            "surface", "--no-anchor", "--no-calibrated-retrieval", "--results", str(tmp_path / "results")]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "fixed-g model" in err and "keep the default --model free-g" in err and "68% with fixed-g" in err


def test_loop_bad_spectra_file_exits_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("wavelength_nm,reflectance,transmittance\n400,0.1\n")
    results = tmp_path / "results"
    assert main(["loop", str(bad), "--results", str(results)]) == 2
    assert "error:" in capsys.readouterr().err
    assert not results.exists() or not any(results.iterdir())


def test_loop_without_leaves_is_a_clear_error(tmp_path, capsys):
    results = tmp_path / "results"
    assert main(["loop", "--results", str(results)]) == 2
    assert "no leaves" in capsys.readouterr().err
    assert main(["loop", "--angers", str(tmp_path / "nowhere"), "--results", str(results)]) == 2
    assert "metadata.csvy" in capsys.readouterr().err
    assert not results.exists()


@pytest.mark.slow  # starts a Dask LocalCluster of 2 worker processes
def test_leaves_fitted_as_dask_tasks_give_the_same_tables(tmp_path):
    """--jobs 2: one task per leaf on a LocalCluster of 2 worker processes; tables identical to --jobs 1."""
    leaves = [str(_leaf_csv(tmp_path / f"leaf{k}.csv")) for k in (1, 2)]
    tables = {}
    for jobs in ("1", "2"):
        results = tmp_path / f"results{jobs}"
        argv = ["loop", *leaves, "--step", "20", "--cv-blocks", "3", "--candidates", "surface", "--no-anchor",
                "--engine", "adding-doubling", "--jobs", jobs, "--results", str(results), "--run-id", "r"]
        assert main(argv) == 0
        tables[jobs] = {name: (results / "r" / name).read_text() for name in ("steps.csv", "before_after.csv")}
    assert tables["1"] == tables["2"]


def test_an_instruments_wavelengths_outside_the_model_are_read_and_left_out(tmp_path):
    # an ASD-like file: 350-2500 nm; the loop fits 400-2450 nm of it
    leaf = _leaf_csv(tmp_path / "leaf.csv")
    lines = leaf.read_text().splitlines()
    first = lines[1].split(",")
    extra = [f"{w:g},{first[1]},{first[2]}" for w in range(350, 400, 20)]
    last = lines[-1].split(",")
    tail = [f"{w:g},{last[1]},{last[2]}" for w in range(2460, 2501, 20)]
    (tmp_path / "asd.csv").write_text("\n".join([lines[0], *extra, *lines[1:], *tail]) + "\n")
    results = tmp_path / "results"
    argv = ["loop", str(tmp_path / "asd.csv"), "--step", "20", "--cv-blocks", "0", "--candidates", "surface",
            "--engine", "adding-doubling", "--no-anchor", "--results", str(results)]
    assert main(argv) == 0
    row = (results / "loop-asd" / "leaves.csv").read_text().splitlines()[1].split(",")
    assert row[1] == str(len(lines) - 1)  # the points of 400-2440 nm, none of 350-380 or 2460-2500


def test_calibrated_retrieval_adds_its_columns_and_uses_the_calibrated_fit(tmp_path):
    import csv

    from harness.io.spectra import read_spectra
    from harness.loop.calibration import fit_calibrated

    spectra = _leaf_csv(tmp_path / "leaf.csv")
    results = tmp_path / "results"
    argv = ["loop", str(spectra), "--step", "20", "--cv-blocks", "3", "--candidates", "surface",
            "--engine", "adding-doubling", "--no-anchor", "--calibrated-retrieval", "--results", str(results)]
    assert main(argv) == 0
    rows = list(csv.DictReader((results / "loop-leaf" / "leaves.csv").open()))
    assert all(f"{q}_calibrated" in rows[0] for q in ("Cab", "Car", "EWT", "LMA"))
    leaf = read_spectra(spectra)
    direct = fit_calibrated(leaf.wavelength_nm, leaf.reflectance, leaf.transmittance)
    assert float(rows[0]["EWT_calibrated"]) == pytest.approx(direct.leaf.water, rel=1e-6)
    assert float(rows[0]["Cab_calibrated"]) == pytest.approx(direct.leaf.chlorophyll, rel=1e-6)
    # turned off, the columns are not there
    assert main(argv[:-3] + ["--no-calibrated-retrieval", "--results", str(tmp_path / "plain")]) == 0
    plain = list(csv.DictReader((tmp_path / "plain" / "loop-leaf" / "leaves.csv").open()))
    assert not any(k.endswith("_calibrated") for k in plain[0])


def test_calibrated_retrieval_recovers_a_leaf_of_its_own_model_and_is_scored():
    """A leaf made by the two-layer slab with the package's calibrated K (its own model: this checks
    that the loop's extra fit uses that model and table, not that the table is right; that is the
    leave-species-out check, results/retrieval-species-cv/)."""
    from harness.loop.calibration import STRUCTURE_EFFECTS, retrieval_coefficients
    from harness.loop.runner import LeafInput, LoopConfig, analyse_leaf
    from harness.report.loop import CALIBRATED_MODEL, retrieval_rows

    wl = np.arange(400.0, 2441.0, 5.0)  # between the table's 10 nm rows too
    truth = LeafBiochemistry(chlorophyll=38, carotenoids=8, anthocyanins=0.3, water=0.011, dry_matter=0.0045,
                             scattering=2.5, scattering_exponent=0.2, g=0.6)
    sim = simulate(truth, wl, STRUCTURE_EFFECTS, {"surface.alpha_deg": 50.0, "two_layer.absorption_share": 0.6,
                                                  "two_layer.scattering_share": 0.2},
                   coefficients=retrieval_coefficients())
    leaf = LeafInput("own", wl, sim.reflectance, sim.transmittance,
                     {"Cab": 38.0, "Car": 8.0, "EWT": 0.011, "LMA": 0.0045})
    config = LoopConfig(step_nm=5.0, candidates=("surface",), cv_blocks=0, anchor=False, engine="adding-doubling",
                        calibrated_retrieval=True)
    result = analyse_leaf(leaf, config)
    fitted = result.calibrated.leaf
    # noise-free, its own model: measured RMSE 6e-8, concentrations within 5e-6 relative
    assert result.calibrated.rmse_r < 1e-5 and result.calibrated.rmse_t < 1e-5
    for field, value in (("water", 0.011), ("dry_matter", 0.0045), ("chlorophyll", 38.0), ("carotenoids", 8.0)):
        assert getattr(fitted, field) == pytest.approx(value, rel=1e-4)
    header, rows = retrieval_rows([result])
    assert {row[0] for row in rows if row[2] == CALIBRATED_MODEL} == {"Cab", "Car", "EWT", "LMA"}
