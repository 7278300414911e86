"""Run manifest: everything needed to repeat a run and compare it byte for byte."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import re
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from harness import __version__
from harness.render import povray
from harness.render.forward import ForwardResult
from harness.model.params import LeafParams
from harness.scene.batch import SCENE_DIR, MediaQuality, scene_files_digest

__all__ = [
    "MAX_LISTED_PARAMETER_SETS",
    "PACKAGES",
    "RUN_SPECIFIC",
    "MANIFEST_FILES",
    "build_manifest",
    "harness_files",
    "package_versions",
    "run_record",
    "params_digest",
    "seeds",
    "write_manifest",
]

PACKAGES = ("numpy", "scipy", "OpenEXR", "PyYAML", "matplotlib")
#: Parameter sets up to this many are written into the manifest value by value;
#: beyond it only their hash (every value is in the run's table anyway).
MAX_LISTED_PARAMETER_SETS = 1000
#: Render-record fields that differ between runs of the same command (a cache hit, the wall time):
#: they go to ``run.json`` beside the manifest.
RUN_SPECIFIC = ("cached", "wall_s")
#: What :func:`write_manifest` itself writes into a run folder, beside the manifest's ``outputs``.
MANIFEST_FILES = ("manifest.json", "run.json")
_PARAM_FIELDS = ("sigma_a", "sigma_s", "g", "thickness")
_SEED_CALL = re.compile(rb"\b(seed|rand)\s*\(")


def params_digest(params: LeafParams) -> str:
    """SHA-256 of the parameter arrays' bytes (float64, in order)."""
    digest = hashlib.sha256()
    for name in _PARAM_FIELDS:
        digest.update(np.ascontiguousarray(getattr(params, name)).tobytes())
    return digest.hexdigest()


def package_versions(packages) -> dict[str, str | None]:
    """Installed version of each package, None where it is not installed."""
    versions = {}
    for package in packages:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return versions


def build_manifest(
    command: list[str], params: LeafParams | None, quality: MediaQuality, result: ForwardResult, outputs: list[str]
) -> dict:
    """A JSON-serialisable record of a run: inputs, software, scenes, renders, outputs
    (``params`` None: a run with no slab parameters of its own to hash)."""
    versions = package_versions(PACKAGES)
    return {
        "harness_version": __version__,
        "command": command,
        "python": sys.version.split()[0],
        "povray_version": povray.povray_version(),
        "packages": versions,
        "scene_files_sha256": scene_files_digest(SCENE_DIR),
        "media_quality": asdict(quality),
        "parameter_sets": 0 if params is None else len(params),
        "parameters_sha256": None if params is None else params_digest(params),
        "parameters": None if params is None else _listed_parameters(params),
        "seeds": seeds(SCENE_DIR),
        "povray_binary": povray.povray_binary(),
        "povray_sandbox": povray.sandbox_status(),
        "renders": [{k: v for k, v in asdict(record).items() if k not in RUN_SPECIFIC} for record in result.renders],
        "outputs": outputs,
        "rerun": "python -m harness " + " ".join(command),
    }


def seeds(scene_dir: Path = SCENE_DIR) -> dict:
    """The run's random seeds: none unless a scene file calls POV-Ray's seed() or rand().

    Media sampling is deterministic (jitter 0 in leaf_slab.inc), so repeated
    renders agree to the bit; this records that, from the scene files themselves.
    """
    calls = {
        path.name: sorted({m.group(1).decode() for m in _SEED_CALL.finditer(path.read_bytes())})
        for path in sorted(scene_dir.glob("*"))
        if path.suffix in (".pov", ".inc") and _SEED_CALL.search(path.read_bytes())
    }
    note = "no random numbers: no scene file calls seed() or rand(); media jitter is 0" if not calls else (
        "scene files call POV-Ray's random number functions; their seeds are in the files hashed above")
    return {"scene_random_calls": calls, "note": note}


def _listed_parameters(params: LeafParams) -> dict | None:
    if len(params) > MAX_LISTED_PARAMETER_SETS:
        return None
    return {name: [float(v) for v in getattr(params, name)] for name in _PARAM_FIELDS}


def run_record(result: ForwardResult) -> dict:
    """What changes from one run of a command to the next: each render's :data:`RUN_SPECIFIC` fields,
    and the machine (its kernel's release string differs between machines of one kind)."""
    return {"platform": platform.platform(),
            "renders": [{k: asdict(record)[k] for k in ("cache_key", *RUN_SPECIFIC)} for record in result.renders]}


def write_manifest(path: Path, manifest: dict, run: dict | None = None) -> None:
    """``manifest.json`` at ``path``; ``run`` (:func:`run_record`), where it lists renders, beside it
    in ``run.json`` (not tracked), so that a rerun leaves the tracked manifest byte-identical."""
    path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    if run is not None and run["renders"]:
        path.with_name("run.json").write_text(json.dumps(run, indent=2, sort_keys=True) + "\n")


def harness_files(folder: Path) -> frozenset[str] | None:
    """Names of the files the harness wrote into the run folder ``folder``, by its own manifest.

    Its ``manifest.json``'s ``outputs`` and :data:`MANIFEST_FILES`, as names in the folder itself
    (an output ``sub/file`` makes ``sub`` the harness's); None where the folder has no manifest, or
    one that is not JSON or has no list of file names under ``outputs`` (then nothing in the folder
    is known to be the harness's).
    """
    try:
        manifest = json.loads((Path(folder) / "manifest.json").read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    outputs = manifest.get("outputs") if isinstance(manifest, dict) else None
    if not isinstance(outputs, list) or not all(isinstance(name, str) for name in outputs):
        return None
    return frozenset(Path(name).parts[0] for name in outputs if Path(name).parts) | frozenset(MANIFEST_FILES)
