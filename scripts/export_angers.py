"""Five ANGERS leaves through the closed loop, exported as scene folders and rendered again in full.

    nice -n 10 .venv/bin/python scripts/export_angers.py [--angers ../shared/data/angers] [--leaves 5]

Each leaf (every k-th by id) goes through ``python -m harness loop``'s closed loop
(:func:`harness.loop.runner.run_leaves`: 5 nm, 400-2450 nm, the adding-doubling slab
engine, candidates surface, bandpass and two_layer, no PROSPECT-D anchor), is
exported at 400-2400 nm every 100 nm (:func:`harness.report.export.write_export`) and
rendered from its folder with POV-Ray's successive orders
(:func:`harness.loop.scene_render.render_scene`), and once more with its faces and
layers as POV-Ray geometry (:func:`harness.loop.scene_render.render_scene_geometry`,
``render-scene --geometry``).  Writes ``results/export-angers/``: ``report.md``,
``comparison.csv`` (model, re-render and geometry render per leaf and wavelength, no
measured spectra), one folder per leaf, ``manifest.json``; the wall times go to the
untracked ``run.json``.  The folder is replaced whole at the end (a temporary folder
renamed into place).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO)]

import numpy as np  # noqa: E402

from harness import __version__  # noqa: E402
from harness.io.spectra import read_angers  # noqa: E402
from harness.loop.runner import LeafInput, LoopConfig, every_kth, run_leaves  # noqa: E402
from harness.loop.scene_render import render_scene, render_scene_geometry  # noqa: E402
from harness.report.export import EXPORT_WAVELENGTHS_NM, write_export  # noqa: E402
from harness.report.manifest import package_versions  # noqa: E402
from harness.report.tables import markdown_table, write_csv  # noqa: E402
from harness.scene.batch import scene_files_digest  # noqa: E402

#: The issue's target for a re-render against the loop's modelled spectrum (R and T, unitless).
TARGET = 0.005


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--angers", type=Path, default=REPO.parent / "shared" / "data" / "angers")
    parser.add_argument("--leaves", type=int, default=5)
    parser.add_argument("--out", type=Path, default=REPO / "results" / "export-angers")
    args = parser.parse_args(argv)
    command = "nice -n 10 .venv/bin/python scripts/export_angers.py" + (
        f" --leaves {args.leaves}" if args.leaves != 5 else "")
    ids = every_kth([p.stem for p in (args.angers / "spectra").glob("*.csvy")], args.leaves)
    spectra = read_angers(args.angers, ids, wavelength_range_nm=(400.0, 2500.0))
    # the fixed-g model: the comparison is of the export's scenes against the loop's spectrum, which
    # g 0.5 keeps to one rendered table
    config = LoopConfig(step_nm=5.0, engine="adding-doubling", model="fixed-g", anchor=False,
                        calibrated_retrieval=False, candidates=("surface", "bandpass", "two_layer"))
    start = time.perf_counter()
    results = run_leaves([LeafInput.from_spectra(s) for s in spectra], config)
    loop_s = time.perf_counter() - start
    args.out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".export-angers-", dir=args.out.parent))
    rows, summary, timings, geometry_rows = [], [], {}, []
    try:
        for r in results:
            fit, leaf_id = r.loop.final, r.leaf.sample_id
            folder = staging / leaf_id
            folder.mkdir()
            wl = np.array([w for w in EXPORT_WAVELENGTHS_NM if fit.wavelength_nm.min() <= w <= fit.wavelength_nm.max()])
            write_export(folder, leaf_id, fit.leaf, fit.effects, fit.effect_params, wl, argv=[],
                         source=f"ANGERS leaf {leaf_id}, the final fit of the closed loop (adding-doubling, 5 nm)",
                         command=command)
            rendering = render_scene(folder)
            geometry = render_scene_geometry(folder)
            exported = rendering.leaf
            on_grid = np.searchsorted(fit.wavelength_nm, wl)
            # leaf.json's model is the loop's own spectrum at these wavelengths
            same = float(max(np.abs(exported.model_r - fit.model_r[on_grid]).max(),
                             np.abs(exported.model_t - fit.model_t[on_grid]).max()))
            dr = rendering.reflectance - exported.model_r
            dt = rendering.transmittance - exported.model_t
            gr = geometry.reflectance - exported.model_r
            gt = geometry.transmittance - exported.model_t
            for k, w in enumerate(wl):
                rows.append([leaf_id, float(w), float(exported.model_r[k]), float(exported.model_t[k]),
                             float(rendering.reflectance[k]), float(rendering.transmittance[k]), float(dr[k]),
                             float(dt[k]), float(geometry.reflectance[k]), float(geometry.transmittance[k]),
                             float(gr[k]), float(gt[k])])
            geometry_rows.append([leaf_id, float(gr.mean()), float(np.abs(gr).max()), float(wl[np.abs(gr).argmax()]),
                                  float(gt.mean()), float(np.abs(gt).max()), float(wl[np.abs(gt).argmax()])])
            summary.append([leaf_id, "+".join(fit.effects), wl.size, len(exported.bands), rendering.slabs,
                            float(np.abs(dr).max()), float(np.abs(dt).max()), same,
                            "yes" if max(np.abs(dr).max(), np.abs(dt).max()) <= TARGET else "no"])
            timings[leaf_id] = {"render_s": round(rendering.seconds, 1), "slabs": rendering.slabs,
                                "geometry_s": round(geometry.seconds, 1)}
            print(f"{leaf_id}: {summary[-1][1]}; max |dR| {summary[-1][5]:.5f}, |dT| {summary[-1][6]:.5f}",
                  file=sys.stderr)
        _write(staging, args, command, config, ids, rows, summary, geometry_rows)
        (staging / "run.json").write_text(json.dumps({"loop_s": round(loop_s, 1), "leaves": timings,
                                                      "wall_s": round(time.perf_counter() - start, 1)},
                                                     indent=2, sort_keys=True) + "\n")
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    if args.out.exists():
        retired = Path(tempfile.mkdtemp(prefix=".export-angers-old-", dir=args.out.parent))
        args.out.rename(retired / args.out.name)
        shutil.rmtree(retired, ignore_errors=True)
    staging.rename(args.out)
    print(f"wrote {args.out}")
    return 0


def _write(folder: Path, args, command: str, config: LoopConfig, ids, rows, summary, geometry_rows) -> None:
    header = ["leaf", "wavelength_nm", "model_R", "model_T", "rendered_R", "rendered_T", "diff_R", "diff_T",
              "geometry_R", "geometry_T", "geometry_diff_R", "geometry_diff_T"]
    write_csv(folder / "comparison.csv", header, rows)
    sum_header = ["leaf", "effects", "wavelengths", "bands", "slabs rendered", "max abs dR", "max abs dT",
                  "leaf.json model vs loop", f"within {TARGET:g}"]
    worst_r = max(s[5] for s in summary)
    worst_t = max(s[6] for s in summary)
    passed = sum(s[8] == "yes" for s in summary)
    lines = [
        "# Fitted ANGERS leaves, exported and rendered again in full",
        "",
        f"{len(summary)} ANGERS leaves, evenly spaced by id ({', '.join(ids)}), "
        "through the closed loop (5 nm, 400-2450 nm, adding-doubling slab engine, candidates "
        f"{', '.join(config.candidates)}, no PROSPECT-D anchor), each final fit exported as a scene folder "
        "(`<leaf>/`, 400-2400 nm every 100 nm) and rendered from that folder by "
        "`python -m harness render-scene <leaf>`: POV-Ray's successive orders with an integrating sphere's "
        "detector for every band's slab(s), then the loop's own effect chain after the slab (interfaces, layer "
        "adding, sphere, bandpass; diffuse-incidence fluxes by adding-doubling).  No measured spectrum is "
        "written here: `comparison.csv` holds the loop's modelled R and T (leaf.json's `model`) and the "
        "re-render, per leaf and wavelength.",
        "",
        f"Rerun: `{command}` (on a shared 2-core machine the loop's fits took about 4 minutes and the "
        "renders of a leaf's 42 slabs 65-86 s from an empty render cache; each run's wall times are in the "
        "untracked `run.json`).",
        "",
        markdown_table(sum_header, summary, digits=5),
        f"Largest |re-render - model| over all leaves and wavelengths: R {worst_r:.5f}, T {worst_t:.5f}; "
        f"{passed} of {len(summary)} leaves within the target {TARGET:g}.  The difference is the POV-Ray slab "
        "engine's against the adding-doubling one the loop fitted with (the effect chain is the same code); "
        "`leaf.json model vs loop` is the exported model against the loop's FitResult at the same wavelengths.",
        "",
        "Effects the loop chose: " + "; ".join(f"{s[0]}: {s[1]}" for s in summary) + ".  "
        + ("None of these leaves took the bandpass, whose folders carry the 1 nm grid around each wavelength "
           "(`tests/test_export.py` checks that path)." if not any("bandpass" in s[1] for s in summary) else ""),
        "",
        "## The same leaves with their faces and layers as POV-Ray geometry",
        "",
        "`python -m harness render-scene <leaf> --geometry` renders each band's leaf whole "
        "(`harness.render.dielectric_orders`): the `surface` effect becomes two smooth dielectric faces of index "
        "n_scale x PROSPECT-D's n(lambda), which POV-Ray refracts and reflects (Fresnel, total internal "
        "reflection) inside its transport, and `two_layer` two stacked layers whose interface the light crosses "
        "with its angular distribution.  The loop's model of the same leaf is PROSPECT's plate formulas for the "
        "faces (isotropic light inside, a cone of incidence of half-angle alpha) and diffuse light between the "
        "layers.  Geometry minus model, per leaf over the wavelengths above (`geometry_*` in `comparison.csv`):",
        "",
        markdown_table(["leaf", "mean dR", "max abs dR", "at nm", "mean dT", "max abs dT", "at nm"],
                       geometry_rows, digits=4),
        "This is not an error of either renderer (both are validated against exact solutions, README "
        "\"Dielectric faces as POV-Ray geometry\"): it is what the loop's analytic effects leave out of the "
        "physics of the leaf they describe, the measure of how far a fitted leaf's parameters would move if it "
        "were fitted with exact faces and layers.",
        "",
    ]
    (folder / "report.md").write_text("\n".join(lines))
    manifest = {
        "command": command, "harness_version": __version__, "inputs": [str(args.angers.name)], "leaves": list(ids),
        "loop_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(config).items()},
        "export_wavelengths_nm": list(EXPORT_WAVELENGTHS_NM), "scene_files_sha256": scene_files_digest(),
        "packages": package_versions(("numpy", "scipy", "iadpython", "prosail")),
        "outputs": ["report.md", "comparison.csv", *ids, "manifest.json"],
        "note": "model vs re-render only; the measured spectra stay in the dataset",
    }
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    sys.exit(main())
