"""Exported leaf folders as run outputs: the folder, its manifest, and the loop report's selection.

:func:`write_export` writes one leaf's scene folder
(:func:`harness.loop.scene_render.export_leaf`) with a ``manifest.json`` (software,
scene hashes, the bands' slabs hashed, the command), so the folder can be
replaced by a rerun like any run folder.  :func:`export_loop_leaves` exports the
leaves a loop report names (best, median and worst noise ratio) into
``<run>/exports/<leaf>/`` and returns the report's section linking them.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from harness.loop.runner import LeafLoop
from harness.loop.scene_render import export_leaf, plan_bands
from harness.model.biochemistry import LeafBiochemistry
from harness.model.params import LeafParams
from harness.render.forward import ForwardResult
from harness.report.manifest import build_manifest, write_manifest
from harness.scene.batch import MediaQuality
from harness.scene.export import ExportError, read_leaf_folder

__all__ = ["EXPORT_WAVELENGTHS_NM", "export_loop_leaves", "exported_leaves", "write_export"]

#: Wavelengths of an exported spectrum unless told otherwise, nm: every 100 nm of 400-2400.
EXPORT_WAVELENGTHS_NM = tuple(float(w) for w in range(400, 2401, 100))


def write_export(folder, leaf_id: str, leaf: LeafBiochemistry, effects: Sequence[str],
                 effect_params: Mapping[str, float], wavelength_nm, *, argv: Sequence[str], source: str,
                 engine: Callable | None = None, model_engine: str | None = None,
                 command: str | None = None) -> list[str]:
    """One leaf's scene folder and its ``manifest.json`` into the existing ``folder``; the names written.

    ``argv``: the arguments of the command that made it (recorded in leaf.json, README.md and the
    manifest: the export command's, or the loop's when its report exports the leaf); ``command``: the
    rerun line, default ``python -m harness`` and ``argv``.
    """
    folder = Path(folder)
    command = command or "python -m harness " + " ".join(argv)
    written = export_leaf(folder, leaf_id, leaf, effects, effect_params, wavelength_nm, engine=engine,
                          model_engine=model_engine, source=source, command=command)
    bands = read_leaf_folder(folder).bands
    d = bands.thickness
    slabs = LeafParams(bands.absorption_depth.T.ravel() / d, bands.scattering_depth.T.ravel() / d, bands.g, d)
    outputs = written + ["manifest.json"]
    manifest = build_manifest(list(argv), slabs, MediaQuality(), ForwardResult(np.zeros(0), np.zeros(0)), outputs)
    manifest.update(note="an exported leaf: scene files, the bands' optical thicknesses (the parameter hash: "
                    "every band's slab, upper layer first), no renders; render with povray leaf.ini or "
                    "python -m harness render-scene", leaf=leaf_id, source=source, rerun=command)
    write_manifest(folder / "manifest.json", manifest)
    return outputs


def exported_leaves(results: Sequence[LeafLoop]) -> list[LeafLoop]:
    """The leaves a loop report exports: lowest, median and highest noise ratio of the final fit."""
    order = sorted(results, key=lambda r: (r.loop.verdict.ratio, r.leaf.sample_id))
    picks = [order[0], order[len(order) // 2], order[-1]] if order else []
    return list({r.leaf.sample_id: r for r in picks}.values())


def export_loop_leaves(run_folder, results: Sequence[LeafLoop], argv: Sequence[str],
                       wavelength_nm=EXPORT_WAVELENGTHS_NM) -> list[str]:
    """Export :func:`exported_leaves` into ``run_folder/exports/<leaf>/``; the report.md section.

    Each leaf's modelled spectrum in its ``leaf.json`` is the loop's, from the slab
    engine its final fit used, at ``wavelength_nm`` (within the fit's range).
    """
    picks = exported_leaves(results)
    if not picks:
        return []
    lines = ["## Exported scenes", "",
             "The leaves with the lowest, median and highest noise ratio, each as a self-contained POV-Ray "
             "scene folder (`python -m harness export RUN LEAF` writes any other): `povray leaf.ini` in the folder "
             "renders the first order of scattering per band; `python -m harness render-scene FOLDER` renders every "
             "order and applies the effects the loop applies after the slab (README.md in each folder says which).",
             ""]
    for r in picks:
        fit = r.loop.final
        wl = np.asarray(wavelength_nm, dtype=float)
        wl = wl[(wl >= fit.wavelength_nm.min()) & (wl <= fit.wavelength_nm.max())]
        folder = Path(run_folder) / "exports" / r.leaf.sample_id
        try:  # e.g. a pile of plates: no media slab to draw; the run keeps its tables
            plan_bands(fit.leaf, wl, fit.effects, fit.effect_params)
            folder.mkdir(parents=True, exist_ok=True)
            write_export(folder, r.leaf.sample_id, fit.leaf, fit.effects, fit.effect_params, wl, argv=argv,
                         source=f"leaf {r.leaf.sample_id}, the final fit of a loop run (full precision), exported "
                         "by its report", engine=fit.engine,
                         model_engine=repr(fit.engine) if fit.engine is not None else None)
        except ExportError as err:
            shutil.rmtree(folder, ignore_errors=True)
            lines.append(f"* {r.leaf.sample_id}: {'+'.join(fit.effects)}; not exported: {err}")
            continue
        lines.append(f"* [{r.leaf.sample_id}](exports/{r.leaf.sample_id}/README.md): "
                     f"{'+'.join(fit.effects)}; noise ratio {r.loop.verdict.ratio:.2f}")
    return lines + [""]
