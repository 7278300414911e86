"""Run manifest: everything needed to repeat a run and compare it byte for byte."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import __version__, povray
from .forward import ForwardResult
from .params import LeafParams
from .scene import SCENE_DIR, MediaQuality, scene_files_digest

PACKAGES = ("numpy", "scipy", "OpenEXR", "PyYAML", "matplotlib")


def params_digest(params: LeafParams) -> str:
    """SHA-256 of the parameter arrays' bytes (float64, in order)."""
    digest = hashlib.sha256()
    for name in ("sigma_a", "sigma_s", "g", "thickness"):
        digest.update(np.ascontiguousarray(getattr(params, name)).tobytes())
    return digest.hexdigest()


def build_manifest(
    command: list[str], params: LeafParams, quality: MediaQuality, result: ForwardResult, outputs: list[str]
) -> dict:
    """A JSON-serialisable record of a run: inputs, software, scenes, renders, outputs."""
    versions = {}
    for package in PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "harness_version": __version__,
        "command": command,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "povray_version": povray.povray_version(),
        "packages": versions,
        "scene_files_sha256": scene_files_digest(SCENE_DIR),
        "media_quality": asdict(quality),
        "parameter_sets": len(params),
        "parameters_sha256": params_digest(params),
        "renders": [asdict(record) for record in result.renders],
        "outputs": outputs,
        "rerun": "python -m harness " + " ".join(command),
    }


def write_manifest(path: Path, manifest: dict) -> None:
    path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
