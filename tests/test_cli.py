"""The command line: outputs, manifest, and bad input that leaves nothing behind."""

import json

import numpy as np
import pytest

from harness.cli import main


def test_forward_writes_table_and_manifest(tmp_path):
    params = tmp_path / "leaves.csv"
    params.write_text("sigma_a,sigma_s,g\n1,2,0\n0.5,1,0.5\n")
    results = tmp_path / "results"
    argv = ["forward", str(params), "--results", str(results), "--cache", str(tmp_path / "c")]
    assert main(argv) == 0
    table = (results / "leaves" / "rt.csv").read_text().splitlines()
    assert table[0] == "sigma_a,sigma_s,g,thickness,reflectance,transmittance"
    first = [float(v) for v in table[1].split(",")]
    # closed form for sigma_a=1, sigma_s=2, g=0, d=1 (README physics section)
    assert first[4] == pytest.approx((2 / 3) * (1 - np.exp(-6)) / 8, rel=5e-3)
    manifest = json.loads((results / "leaves" / "manifest.json").read_text())
    assert manifest["parameter_sets"] == 2
    assert manifest["povray_version"].startswith("3.7")
    assert set(manifest["scene_files_sha256"]) >= {"leaf_batch.pov", "leaf_slab.inc"}
    # Byte-identical table on a rerun (served from the cache this time).
    before = (results / "leaves" / "rt.csv").read_bytes()
    assert main(argv) == 0
    assert (results / "leaves" / "rt.csv").read_bytes() == before
    assert json.loads((results / "leaves" / "run.json").read_text())["renders"][0]["cached"]


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "file is empty"),
        ("sigma_a,g\n1,0\n", "missing column"),
        ("sigma_a,sigma_s,g\n", "no data rows"),
        ("sigma_a,sigma_s,g\n1,2\n", ":2: row has 2 fields"),
        ("sigma_a,sigma_s,g\n1 } #system(\"rm\"),2,0\n", "not a number"),
        ("sigma_a,sigma_s,g\nnan,2,0\n", ":2: sigma_a is not a number"),
        ("sigma_a,sigma_s,g\n-1,2,0\n", "must be >= 0"),
        ("sigma_a,sigma_s,g\n1,2,1.5\n", "g must lie"),
    ],
)
def test_bad_parameter_file_fails_cleanly(tmp_path, capsys, text, message):
    params = tmp_path / "bad.csv"
    params.write_text(text)
    results = tmp_path / "results"
    assert main(["forward", str(params), "--results", str(results), "--cache", str(tmp_path / "c")]) == 2
    assert message in capsys.readouterr().err
    assert not results.exists() or not any(results.iterdir())
    assert not (tmp_path / "c").exists()  # nothing rendered, nothing cached


def test_validate_passes_and_writes_report(tmp_path):
    results = tmp_path / "results"
    assert main(["validate", "--results", str(results), "--cache", str(tmp_path / "c")]) == 0
    folder = results / "validation"
    assert {p.name for p in folder.iterdir()} == {"validation.csv", "validation.png", "summary.md", "manifest.json", "run.json",
                                                 "index.html"}
    assert "Result: PASS" in (folder / "summary.md").read_text()
    assert len((folder / "validation.csv").read_text().splitlines()) == 201
    assert [p.name for p in results.iterdir()] == ["validation"]  # no staging left behind


@pytest.mark.parametrize("argv", [["validate", "--workers", "0"], ["forward", "x.csv", "--workers", "-3"],
                                  ["loop", "x.csv", "--jobs", "0"], ["generalise", "--jobs", "-1"],
                                  ["loop", "x.csv", "--jobs", "two"]])
def test_counts_below_one_are_argument_errors(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert "must be >= 1" in err or "is not an integer" in err


def test_generalise_refuses_a_retrieval_cv_without_angers_before_any_fit(tmp_path, capsys):
    results = tmp_path / "results"
    assert main(["generalise", "--retrieval-cv", "--results", str(results)]) == 2
    assert "--retrieval-cv needs --angers" in capsys.readouterr().err
    assert not results.exists()
    assert main(["generalise", "--angers", str(tmp_path), "--results", str(results)]) == 2  # no metadata.csvy
    assert "no metadata.csvy" in capsys.readouterr().err
    assert not results.exists()


def test_version(capsys):
    from harness import __version__

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0 and capsys.readouterr().out.strip().endswith(__version__)


def _forward_run(tmp_path, *extra):
    params = tmp_path / "leaves.csv"
    params.write_text("sigma_a,sigma_s,g\n1,2,0\n")
    return ["forward", str(params), "--results", str(tmp_path / "results"), "--cache", str(tmp_path / "c"), *extra]


def test_rerun_refuses_to_delete_a_users_file_unless_forced(tmp_path, capsys):
    folder = tmp_path / "results" / "leaves"
    assert main(_forward_run(tmp_path)) == 0
    (folder / "notes.txt").write_text("my notes\n")
    (folder / "extra").mkdir()
    written = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    capsys.readouterr()
    assert main(_forward_run(tmp_path)) == 2
    err = capsys.readouterr().err
    assert "holds files the harness did not write" in err and "extra/, notes.txt;" in err and "--force" in err
    # nothing lost, nothing staged
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == written
    assert [p.name for p in (tmp_path / "results").iterdir()] == ["leaves"]
    # the harness's own files (rt.csv, manifest.json, run.json) never block a rerun; --force replaces the folder whole
    assert main(_forward_run(tmp_path, "--force")) == 0
    assert {p.name for p in folder.iterdir()} == {"rt.csv", "manifest.json", "run.json"}
    assert main(_forward_run(tmp_path)) == 0


def test_folder_without_a_manifest_is_not_the_harnesss(tmp_path, capsys):
    folder = tmp_path / "results" / "leaves"
    folder.mkdir(parents=True)
    (folder / "rt.csv").write_text("mine\n")
    assert main(_forward_run(tmp_path)) == 2
    assert "no readable manifest.json" in capsys.readouterr().err
    assert (folder / "rt.csv").read_text() == "mine\n"


def test_harness_files_reads_the_manifest(tmp_path):
    from harness.report.manifest import harness_files

    assert harness_files(tmp_path) is None
    (tmp_path / "manifest.json").write_text("{not json")
    assert harness_files(tmp_path) is None
    (tmp_path / "manifest.json").write_text(json.dumps({"outputs": ["a.csv", "b.png", "exports/leaf/leaf.pov"]}))
    assert harness_files(tmp_path) == {"a.csv", "b.png", "exports", "manifest.json", "run.json"}


def _leaf_table(path, scale=1.0, first=780, last=920):
    """A plain R, T table of the reference PROSPECT-D leaf (prosail) at 1 nm."""
    from harness.io.prospect_targets import prospect_spectra

    s = prospect_spectra(path.stem)
    keep = (s.wavelength_nm >= first) & (s.wavelength_nm <= last)
    rows = [f"{w:g},{r * scale:.6f},{t * scale:.6f}" for w, r, t in
            zip(s.wavelength_nm[keep], s.reflectance[keep], s.transmittance[keep])]
    path.write_text("wavelength,R,T\n" + "\n".join(rows) + "\n")
    return s


def _stop_at_the_first_render(monkeypatch):
    """reproduce() replaced by one that records what the command built, then fails as POV-Ray would:
    a real run of the smallest reproduce takes about 55 s on 2 cores (its fit, Figure 3's targets, the
    scene profile), so the plumbing is checked up to the renders."""
    from harness.fit import reproduce as reproduce_module
    from harness.render.povray import PovrayError

    seen = {}

    def fake(config, *, targets=None, progress=None, **kwargs):
        seen.update(config=config, targets=targets)
        raise PovrayError("stopped by the test before rendering")

    monkeypatch.setattr(reproduce_module, "reproduce", fake)
    return seen


def _reproduce_argv(tmp_path, *targets, extra=()):
    return ["reproduce", "--targets", *map(str, targets), "--wl-min", "800", "--wl-max", "900", "--step", "50",
            "--results", str(tmp_path / "results"), "--cache", str(tmp_path / "c"), *extra]


def test_reproduce_takes_the_users_target_files(tmp_path, monkeypatch, capsys):
    seen = _stop_at_the_first_render(monkeypatch)
    a = _leaf_table(tmp_path / "leafA.csv")
    _leaf_table(tmp_path / "leafB.csv", scale=100.0)  # in percent
    assert main(_reproduce_argv(tmp_path, tmp_path / "leafA.csv", tmp_path / "leafB.csv",
                                extra=["--scale", "1"])) == 2
    assert "leafB" in capsys.readouterr().err  # percent refused at reading, before anything renders
    assert not seen
    _leaf_table(tmp_path / "leafB.csv")
    assert main(_reproduce_argv(tmp_path, tmp_path / "leafA.csv", tmp_path / "leafB.csv")) == 2
    assert "stopped by the test before rendering" in capsys.readouterr().err
    config, targets = seen["config"], seen["targets"]
    assert config.targets == "files" and config.target_files == (tmp_path / "leafA.csv", tmp_path / "leafB.csv")
    assert targets.source == "files" and targets.ids == ("leafA", "leafB")
    np.testing.assert_array_equal(targets.wavelength_nm, [800.0, 850.0, 900.0])
    # the file's own values (written with 6 decimals) at the asked wavelengths
    np.testing.assert_allclose(targets.reflectance[0], a.reflectance[[400, 450, 500]], atol=5e-7)
    assert "leafA.csv" in targets.description
    assert not (tmp_path / "results").exists() or not any((tmp_path / "results").iterdir())


def test_reproduce_keeps_its_named_sets(tmp_path, monkeypatch):
    seen = _stop_at_the_first_render(monkeypatch)
    assert main(_reproduce_argv(tmp_path, "prospect", extra=["--leaves", "2"])) == 2
    assert seen["config"].targets == "prospect" and seen["targets"].shape == (2, 3)


def _written(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("make, message", [
    (lambda d: d / "missing.csv", "missing.csv: cannot read file"),
    (lambda d: _written(d / "empty.csv", ""), "empty.csv: file is empty"),
    (lambda d: _written(d / "leaf.xlsx", "x"), "unknown spectra format '.xlsx'"),
    (lambda d: _written(d / "bad.csv", "wavelength,R,T\n800,0.4,x\n"), "bad.csv:2:"),
    (lambda d: (_leaf_table(d / "short.csv", first=850), d / "short.csv")[1],
     "800-900 nm asked for, outside the data's 850-920 nm"),
])
def test_reproduce_refuses_unreadable_target_files(tmp_path, monkeypatch, capsys, make, message):
    seen = _stop_at_the_first_render(monkeypatch)
    assert main(_reproduce_argv(tmp_path, make(tmp_path))) == 2
    assert message in capsys.readouterr().err
    assert not seen  # refused before anything was rendered


def test_reproduce_refuses_a_set_name_among_files(tmp_path, monkeypatch, capsys):
    seen = _stop_at_the_first_render(monkeypatch)
    _leaf_table(tmp_path / "leafA.csv")
    assert main(_reproduce_argv(tmp_path, "angers", tmp_path / "leafA.csv")) == 2
    assert "not both" in capsys.readouterr().err and not seen


def test_reproduce_refuses_two_files_of_one_leaf(tmp_path, monkeypatch, capsys):
    seen = _stop_at_the_first_render(monkeypatch)
    (tmp_path / "x").mkdir()
    _leaf_table(tmp_path / "leafA.csv")
    _leaf_table(tmp_path / "x" / "leafA.csv")
    assert main(_reproduce_argv(tmp_path, tmp_path / "leafA.csv", tmp_path / "x" / "leafA.csv")) == 2
    assert "are both leaf 'leafA'" in capsys.readouterr().err and not seen


def _small_reproduction(**changes):
    from harness.fit.reproduce import ReproduceConfig

    return ReproduceConfig(**{"targets": "prospect", "leaves": 1, "step_nm": 50.0, "wavelength_min": 800.0,
                              "wavelength_max": 900.0, "parameterisations": ("physical",), "surfaces": False,
                              "degeneracy_starts": 0, "profile_effects": False, **changes})


def test_reproduce_bars_name_their_stage_and_show_an_eta():
    import io

    from harness.fit.inversion import closed_form_model
    from harness.fit.reproduce import reproduce
    from harness.progress import TqdmProgress

    stream = io.StringIO()
    # visible wavelengths: targets a single-scattering slab reaches, so the degeneracy experiment runs
    reproduce(_small_reproduction(degeneracy_starts=3, wavelength_min=500.0, wavelength_max=700.0, step_nm=100.0),
              model_factory=lambda s: closed_form_model, progress=TqdmProgress(stream, mininterval=0))
    bars = stream.getvalue()
    assert "single/physical: fit " in bars and "single/physical: degeneracy: fit " in bars
    assert "<" in bars and "%|" in bars  # tqdm's [elapsed<remaining] and its bar


def test_reproduce_on_a_pipe_draws_no_bar(tmp_path, monkeypatch, capsys):
    """The whole command on the user's file, the closed form in place of POV-Ray (no renders):
    stderr, not a terminal here, gets the log lines and no progress bar."""
    from harness.fit import reproduce as reproduce_module
    from harness.fit.inversion import closed_form_model

    monkeypatch.setattr(reproduce_module, "forward_model", lambda scattering, config, **kw: closed_form_model)
    monkeypatch.setattr(reproduce_module, "setting_effects", lambda *a, **kw: [])
    _leaf_table(tmp_path / "leafA.csv")
    argv = _reproduce_argv(tmp_path, tmp_path / "leafA.csv", extra=[
        "--parameterisation", "physical", "--no-surfaces", "--comparison-targets", "0", "--degeneracy-starts", "3"])
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "single/physical: RMSE R" in captured.err  # the log still reports each stage
    assert "\r" not in captured.err and "%|" not in captured.err and "it/s" not in captured.err
    manifest = json.loads((tmp_path / "results" / "reproduce-leafA" / "manifest.json").read_text())
    assert manifest["targets"]["ids"] == ["leafA"]
    assert "leafA.csv" in manifest["targets"]["description"] and str(tmp_path / "leafA.csv") in manifest["command"]


def test_reproduce_search_reaches_the_config(tmp_path, monkeypatch):
    seen = _stop_at_the_first_render(monkeypatch)
    assert main(_reproduce_argv(tmp_path, "prospect", extra=["--leaves", "1"])) == 2
    assert seen["config"].search == "renders"
    assert main(_reproduce_argv(tmp_path, "prospect", extra=["--leaves", "1", "--search", "closed-form"])) == 2
    assert seen["config"].search == "closed-form"
