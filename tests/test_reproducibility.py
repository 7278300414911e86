"""Reproducibility: the same command twice gives byte-identical tables, and
the manifest records what is needed to repeat a run.

tests/test_cli.py reruns a command from the cache; here both runs render.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json

import pytest

from harness.report import manifest
from harness.render import povray
from harness.cli import main
from harness.scene.batch import SCENE_DIR

pytestmark = pytest.mark.requires_povray

LEAVES = "sigma_a,sigma_s,g,thickness\n1,2,0,1\n0.5,1,0.5,1\n0.02,0.3,-0.7,2\n3,0.1,0.5,0.5\n0,4,0.9,1\n"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The same forward command run twice, each from an empty cache: two run folders."""
    root = tmp_path_factory.mktemp("twice")
    params = root / "leaves.csv"
    params.write_text(LEAVES)
    folders = []
    for run in ("first", "second"):
        results = root / run
        assert main(["forward", str(params), "--results", str(results), "--cache", str(root / f"cache-{run}")]) == 0
        folders.append(results / "leaves")
    return params, folders


def test_same_command_twice_renders_byte_identical_tables(two_runs):
    _, (first, second) = two_runs
    assert (first / "rt.csv").read_bytes() == (second / "rt.csv").read_bytes()
    for folder in (first, second):  # both were rendered, neither served from a cache
        assert not any(r["cached"] for r in json.loads((folder / "run.json").read_text())["renders"])


def test_manifest_records_what_repeats_the_run(two_runs):
    params_csv, (first, _) = two_runs
    m = json.loads((first / "manifest.json").read_text())
    assert m["povray_version"] == povray.povray_version()
    assert m["povray_binary"] == povray.povray_binary()
    assert m["scene_files_sha256"] == {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in SCENE_DIR.iterdir() if p.suffix in (".pov", ".inc")
    }
    assert m["packages"] == {name: importlib.metadata.version(name) for name in manifest.PACKAGES}
    rows = [line.split(",") for line in params_csv.read_text().splitlines()[1:]]
    for k, name in enumerate(("sigma_a", "sigma_s", "g", "thickness")):
        assert m["parameters"][name] == [float(row[k]) for row in rows]
    assert m["seeds"] == {"scene_random_calls": {}, "note": manifest.seeds()["note"]}
    assert m["media_quality"] == {"method": 2, "intervals": 100, "samples": 3, "aa_level": 1}
    assert m["povray_sandbox"] == json.loads(json.dumps(povray.sandbox_status()))
    assert m["rerun"].startswith("python -m harness forward ")


def test_seeds_name_scene_files_that_draw_random_numbers(tmp_path):
    (tmp_path / "a.pov").write_text('#declare S = seed(42);\n#declare X = rand(S);\n')
    (tmp_path / "b.inc").write_text("#declare Y = 1;\n")
    assert manifest.seeds(tmp_path)["scene_random_calls"] == {"a.pov": ["rand", "seed"]}
    assert manifest.seeds(SCENE_DIR)["scene_random_calls"] == {}


def test_many_parameter_sets_are_recorded_by_hash_only():
    from harness.model.params import LeafParams

    many = LeafParams(sigma_a=[0.1] * (manifest.MAX_LISTED_PARAMETER_SETS + 1), sigma_s=0.2)
    assert manifest._listed_parameters(many) is None
    assert manifest._listed_parameters(many[:3]) == {
        "sigma_a": [0.1] * 3, "sigma_s": [0.2] * 3, "g": [0.0] * 3, "thickness": [1.0] * 3
    }


def test_render_chunks_depend_on_the_tile_count_only():
    """Even, contiguous, covering; mid-size batches split for the cores, large ones capped at TILES_PER_RENDER."""
    from harness.render.forward import SPLIT_MIN_TILES, SPLIT_RENDERS, TILES_PER_RENDER, _chunks

    for n in (0, 1, SPLIT_MIN_TILES - 1, 2 * SPLIT_MIN_TILES, 1000, TILES_PER_RENDER + 1, 10_000, 12_345):
        chunks = _chunks(n)
        sizes = [c.stop - c.start for c in chunks]
        assert sum(sizes) == n and all(a.stop == b.start for a, b in zip(chunks, chunks[1:]))
        assert not sizes or (max(sizes) - min(sizes) <= 1 and max(sizes) <= TILES_PER_RENDER)
        if n >= SPLIT_RENDERS * SPLIT_MIN_TILES:
            assert len(chunks) >= SPLIT_RENDERS
    assert [c.stop - c.start for c in _chunks(SPLIT_MIN_TILES - 1)] == [SPLIT_MIN_TILES - 1]
