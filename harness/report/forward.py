"""The report of ``python -m harness forward``: the rendered R and T of each parameter set, and the manifest."""

from __future__ import annotations

from pathlib import Path

from harness.model.params import PARAM_COLUMNS, LeafParams
from harness.render.forward import ForwardResult
from harness.report.manifest import build_manifest, run_record, write_manifest
from harness.report.tables import write_csv
from harness.scene.batch import MediaQuality

__all__ = ["write_forward"]


def write_forward(folder, params: LeafParams, quality: MediaQuality, result: ForwardResult,
                  argv: list[str]) -> list[str]:
    """``rt.csv`` (the parameters, then R and T, one row per set) and ``manifest.json`` into ``folder``; the names."""
    folder = Path(folder)
    rows = [[*(getattr(params, c)[i] for c in PARAM_COLUMNS), result.reflectance[i], result.transmittance[i]]
            for i in range(len(params))]
    write_csv(folder / "rt.csv", [*PARAM_COLUMNS, "reflectance", "transmittance"], rows)
    write_manifest(folder / "manifest.json", build_manifest(argv, params, quality, result, ["rt.csv"]),
                   run_record(result))
    return ["rt.csv", "manifest.json"]
