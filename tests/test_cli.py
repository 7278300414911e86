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
    (tmp_path / "manifest.json").write_text(json.dumps({"outputs": ["a.csv", "b.png"]}))
    assert harness_files(tmp_path) == {"a.csv", "b.png", "manifest.json", "run.json"}
