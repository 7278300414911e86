"""Command line: ``python -m harness <command>``.

Only this layer touches the layout of ``results/``: each run writes into a
temporary folder beside ``results/<run-id>/`` and renames it into place when
everything is written, so a failed run leaves nothing partial behind.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import numpy as np

from harness.render.backend import TaskError
from harness.render.cache import RenderCache, default_cache_dir
from harness.render.forward import ForwardResult, forward
from harness.report.manifest import build_manifest, package_versions, write_manifest
from harness.model.params import PARAM_COLUMNS, LeafParams, ParameterError, read_params_csv
from harness.render.povray import PovrayError
from harness.scene.batch import MediaQuality
from harness.physics.single_scattering import slab_single_scattering
from harness.validate.validation import ABS_TOL, REL_TOL, Comparison, validation_grid



def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args, list(sys.argv[1:] if argv is None else argv))
    except (ParameterError, PovrayError, InputError, FileNotFoundError, TaskError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; finished renders are cached, rerun the same command to resume", file=sys.stderr)
        return 130


class InputError(ValueError):
    """A user-supplied file cannot be used."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m harness",
        description="Leaf reflectance and transmittance with POV-Ray media scenes.",
    )
    sub = parser.add_subparsers(required=True, metavar="command")

    def common(p):
        p.add_argument("--results", type=Path, default=Path("results"), help="results folder (default: results)")
        p.add_argument("--run-id", help="sub-folder of --results for this run")
        p.add_argument("--workers", type=int, default=None, help="POV-Ray processes at once (default: CPUs)")
        p.add_argument("--cache", type=Path, default=None, help=f"render cache (default: {default_cache_dir()})")
        p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="Dask scheduler to render on, e.g. tcp://host:8786 (default: $POVLEAF_SCHEDULER, "
                       "else this machine)")
        p.add_argument("--intervals", type=int, default=MediaQuality.intervals, help="media intervals per ray")
        p.add_argument("--samples", type=int, default=MediaQuality.samples, help="media samples per interval")

    validate = sub.add_parser(
        "validate",
        help="render the 200-slab grid and compare with the closed-form single-scattering solution",
        description="Render single-scattering slabs over tau 0.05-10, albedo 0.01-0.99 and "
        "g -0.9..0.9 and compare R and T with the exact solution.",
    )
    common(validate)
    validate.set_defaults(run=_validate, default_run_id="validation")

    fwd = sub.add_parser(
        "forward",
        help="render R and T for the parameter sets of a CSV file",
        description="Read a CSV with columns sigma_a, sigma_s, g and optionally thickness "
        "(coefficients in 1/length, thickness in the same length unit, default 1) and render "
        "nadir R and T of each slab.",
    )
    fwd.add_argument("params", type=Path, help="CSV of parameter sets")
    common(fwd)
    fwd.set_defaults(run=_forward, default_run_id=None)

    rep = sub.add_parser(
        "reproduce",
        help="fit every wavelength of a leaf set (HyperBlend section 2.2) and write Figures 3-6 and the RMSE table",
        description="Per-wavelength fit of measured (ANGERS) or embedded PROSPECT-D leaves for each scattering "
        "model and parameterisation; writes results/reproduce-<targets>/ (PNG, CSV, summary.md, manifest.json).",
    )
    rep.add_argument("--targets", choices=("auto", "angers", "prospect"), default="auto",
                     help="auto: ANGERS when its folder is found, else the embedded PROSPECT-D set")
    rep.add_argument("--angers", type=Path, default=None, help="ANGERS folder (default: $ANGERS_DIR or ../shared/data/angers)")
    rep.add_argument("--leaves", type=int, default=28, help="number of leaves (ANGERS: the first by id)")
    rep.add_argument("--step", type=float, default=5.0, help="wavelength step, nm")
    rep.add_argument("--wl-min", type=float, default=400.0, help="first wavelength, nm")
    rep.add_argument("--wl-max", type=float, default=2300.0, help="last wavelength, nm")
    rep.add_argument("--scattering", nargs="+", default=["single"],
                     help="scattering models: single and/or multiple")
    rep.add_argument("--multiple-model", choices=("table", "render"), default="table",
                     help="multiple scattering: table = interpolate 630 rendered slabs (rendered once, then "
                     "cached: about 20 min on 2 cores); render = every evaluation (1-3 s each on 2 cores)")
    rep.add_argument("--detector", choices=("nadir", "hemispherical"), default="nadir",
                     help="nadir: HyperBlend's cameras; hemispherical: an integrating sphere (multiple scattering only)")
    rep.add_argument("--grid-depths", type=float, nargs="+", default=None, help="optical depths of the start grid")
    rep.add_argument("--grid-g", type=float, nargs="+", default=None, help="asymmetries of the start grid")
    rep.add_argument("--parameterisation", nargs="+", default=["hyperblend", "physical"], help="parameterisations")
    rep.add_argument("--start", choices=("grid", "polynomial"), default="grid", help="starting points")
    rep.add_argument("--tol", type=float, default=2.5e-4, help="max(|dR|, |dT|) that counts as fitted")
    rep.add_argument("--max-iterations", type=int, default=30, help="optimiser iterations at most")
    rep.add_argument("--no-surfaces", action="store_true", help="skip parameter surfaces and the inversion comparison")
    rep.add_argument("--lattice-step", type=float, nargs=2, default=(0.005, 0.02), metavar=("DR", "DT"),
                     help="(r, t) spacing of the surface lattice")
    rep.add_argument("--comparison-targets", type=int, default=200, help="targets of the inversion comparison (0: skip it)")
    rep.add_argument("--degeneracy-starts", type=int, default=6,
                     help="random starts per target in the degeneracy experiment (0: skip it)")
    common(rep)
    rep.set_defaults(run=_reproduce, default_run_id=None)
    crossval = sub.add_parser(
        "crossval",
        help="multiple scattering: POV-Ray against adding-doubling (iadpython) and Blender Cycles (bpy)",
        description="Render the slab grid (albedo 0.3-0.999, tau 0.1-20, g 0-0.9) with POV-Ray single and "
        "multiple scattering, compare with adding-doubling (hemispherical and nadir) and with Cycles (nadir).",
    )
    crossval.add_argument("--fast", action="store_true", help="the 8-slab subset of the test command")
    crossval.add_argument("--cycles-samples", type=int, default=65536, help="Cycles paths per value")
    common(crossval)
    crossval.set_defaults(run=_crossval, default_run_id="crossval")
    loop = sub.add_parser(
        "loop",
        help="closed loop on measured leaves: fit, diagnose, add effects; report against PROSPECT-D",
        description="For each leaf (spectra files, or --angers DIR --leaves N): fit the single-scattering "
        "baseline, run the closed loop from multiple scattering + sphere detection (harness.loop.closed_loop), invert "
        "PROSPECT-D on the same points; writes results/<run-id>/ (report.md, CSV tables, PNG figures, manifest.json).",
    )
    loop.add_argument("spectra", nargs="*", type=Path, help="spectra files (.csvy, .csv wavelength_nm,reflectance,"
                      "transmittance, .toml)")
    loop.add_argument("--angers", type=Path, default=None, help="ANGERS folder (metadata.csvy, spectra/)")
    loop.add_argument("--leaves", type=int, default=40, help="with --angers: this many leaves, every k-th by id")
    loop.add_argument("--step", type=float, default=5.0, help="wavelength step, nm (default 5)")
    loop.add_argument("--wl-min", type=float, default=400.0, help="first wavelength, nm")
    loop.add_argument("--wl-max", type=float, default=2450.0, help="last wavelength, nm")
    loop.add_argument("--cv-blocks", type=int, default=5, help="blocked-CV folds (0: BIC only)")
    loop.add_argument("--candidates", nargs="+", default=None, help="effects the loop may add "
                      "(default surface bandpass two_layer)")
    loop.add_argument("--no-anchor", action="store_true", help="skip the PROSPECT-D inversion")
    loop.add_argument("--engine", choices=("povray", "adding-doubling"), default="povray",
                      help="multiple-scattering slab engine: povray = a table of POV-Ray renders (cached), "
                      "adding-doubling = iadpython's exact solution (default povray)")
    loop.add_argument("--cache", type=Path, default=None, help="render cache folder (default: $POVLEAF_CACHE "
                      "or ~/.cache/povleaf)")
    loop.add_argument("--jobs", type=int, default=1, help="leaves at once: Dask worker processes on this machine "
                      "(default 1: in this process)")
    loop.add_argument("--scheduler", metavar="ADDRESS", default=None,
                      help="Dask scheduler to fit the leaves on, e.g. tcp://host:8786 (default: $POVLEAF_SCHEDULER)")
    loop.add_argument("--results", type=Path, default=Path("results"), help="results folder (default: results)")
    loop.add_argument("--run-id", help="sub-folder of --results (default: loop-angers or loop-<first file stem>)")
    loop.set_defaults(run=_loop, default_run_id=None)
    return parser


def _crossval(args, argv) -> int:
    from harness.validate.cross_validation import COLUMNS, cross_validate, crossval_grid, summary_markdown
    from harness.render.multiple_scattering import OrdersQuality

    params = crossval_grid(fast=args.fast)
    quality = OrdersQuality(media=MediaQuality(intervals=args.intervals, samples=args.samples))
    cache = RenderCache(args.cache) if args.cache else None
    cv = cross_validate(params, quality=quality, cache=cache, cycles_samples=args.cycles_samples,
                        progress=lambda order, left: print(f"order {order}: {left} slabs iterating", file=sys.stderr))
    run_id = args.run_id or (args.default_run_id + ("-fast" if args.fast else ""))
    with _run_folder(args.results, run_id) as folder:
        _write_csv(folder / "crossval.csv", COLUMNS, [[row[c] for c in COLUMNS] for row in cv.rows()])
        (folder / "summary.md").write_text(summary_markdown(cv, quality))
        _plot_crossval(folder / "crossval.png", cv)
        outputs = ["crossval.csv", "summary.md", "crossval.png"]
        empty = ForwardResult(np.zeros(0), np.zeros(0))
        manifest = build_manifest(argv, params, quality.media, empty, outputs)
        manifest.update(orders_quality=asdict(quality), cycles_samples=cv.cycles_samples, cycles_seed=1,
                        renders=cv.renders, packages_crossval=package_versions(("iadpython", "bpy")))
        write_manifest(folder / "manifest.json", manifest)
    print(f"{len(params)} slabs: {'PASS' if cv.passed else 'FAIL'}; wrote {args.results / run_id}")
    return 0 if cv.passed else 1


def _loop(args, argv) -> int:
    """``loop``: the closed loop per leaf, then report.md, tables, figures and manifest in one run folder."""
    from dataclasses import asdict

    from harness.model.biochemistry import leaf_params
    from harness.loop.runner import LeafInput, LoopConfig, every_kth, figures, loop_engine, markdown, run_leaves, tables
    from harness.model.prospect_coefficients import read_prospect_d
    from harness.io.spectra import SpectraError, read_angers, read_spectra

    try:
        config = LoopConfig(step_nm=args.step, wl_min=args.wl_min, wl_max=args.wl_max, cv_blocks=args.cv_blocks,
                            anchor=not args.no_anchor, engine=args.engine,
                            **({"candidates": tuple(args.candidates)} if args.candidates else {}))
        if args.angers is not None and args.spectra:
            raise InputError("give spectra files or --angers DIR, not both")
        if args.angers is not None:
            if not (args.angers / "metadata.csvy").is_file():
                raise InputError(f"{args.angers}: no metadata.csvy here (expected an ANGERS folder)")
            ids = every_kth([p.stem for p in (args.angers / "spectra").glob("*.csvy")], args.leaves)
            spectra = read_angers(args.angers, ids, wavelength_range_nm=(400.0, 2500.0))
            source = f"ANGERS ({args.angers.name}/, every {max(1, len(list((args.angers / 'spectra').glob('*.csvy'))) // args.leaves)}-th leaf by id)"
        elif args.spectra:
            spectra = [read_spectra(p, wavelength_range_nm=(400.0, 2500.0)) for p in args.spectra]
            source = ", ".join(p.name for p in args.spectra)
        else:
            raise InputError("no leaves: give spectra files or --angers DIR")
        leaves = [LeafInput.from_spectra(s) for s in spectra]
        run_id = args.run_id or ("loop-angers" if args.angers is not None else f"loop-{args.spectra[0].stem}")
        start = time.perf_counter()
        if config.engine == "povray":
            print("POV-Ray slab table (multiple scattering, integrating sphere, g 0.5): rendering what the render "
                  "cache lacks (about 10 min on 2 cores the first time)...", file=sys.stderr)
        engine = loop_engine(config.engine, cache=RenderCache(args.cache) if args.cache else None,
                             scheduler=args.scheduler)
        results = run_leaves(leaves, config, workers=args.jobs, scheduler=args.scheduler, engine=engine,
                             progress=lambda m: print(m, file=sys.stderr))
    except (SpectraError, ValueError) as err:
        raise InputError(str(err)) from err
    wall = time.perf_counter() - start
    tabs = tables(results, config)
    with _run_folder(args.results, run_id) as folder:
        outputs = list(tabs)
        for name, (header, rows) in tabs.items():
            with (folder / name).open("w", newline="") as stream:
                writer = csv.writer(stream, lineterminator="\n")
                writer.writerow(header)
                writer.writerows([[f"{v:.9g}" if isinstance(v, (float, np.floating)) else v for v in row]
                                  for row in rows])
        import matplotlib.pyplot as plt

        for name, fig in figures(results).items():
            fig.savefig(folder / name, dpi=110)
            plt.close(fig)
            outputs.append(name)
        outputs += ["report.md", "manifest.json"]
        command = "python -m harness " + " ".join(argv)
        (folder / "report.md").write_text(markdown(results, config, tabs, source=source, command=command,
                                                   outputs=outputs, wall_seconds=wall, workers=args.jobs))
        table = read_prospect_d()
        slabs = [leaf_params(r.loop.final.leaf, table.at(r.wavelength_nm)) for r in results]
        params = LeafParams(*(np.concatenate([getattr(p, k) for p in slabs]) for k in PARAM_COLUMNS))
        manifest = build_manifest(argv, params, MediaQuality(), ForwardResult(np.zeros(0), np.zeros(0)), outputs)
        engine_note = (f"multiple scattering from {engine!r}: POV-Ray renders (forward(..., scattering='multiple', "
                       "detector='hemispherical')) tabulated, diffuse-incidence fluxes by adding-doubling"
                       if engine is not None else "multiple scattering from the tabulated adding-doubling")
        manifest.update(
            note=f"{engine_note}; single scattering (the baseline) in closed form; parameter hash = the final "
            "fitted slabs",
            loop_config=asdict(config), source=source, leaves=[r.leaf.sample_id for r in results],
            inputs=[str(p) for p in args.spectra] or [str(args.angers)], wall_seconds=round(wall, 1), jobs=args.jobs,
            packages_loop=package_versions(("prosail", "iadpython")),
        )
        write_manifest(folder / "manifest.json", manifest)
    for r in results:
        print(f"{r.leaf.sample_id}: added {', '.join(r.loop.added) or 'nothing'}", file=sys.stderr)
    print(f"{len(results)} leaves; wrote {args.results / run_id}")
    return 0


def _plot_crossval(path: Path, cv) -> None:
    """Rows: hemispherical R, T (POV-Ray multiple vs adding-doubling); nadir R, T
    (POV-Ray single and multiple vs Cycles).  Columns: g."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = cv.values
    gs = np.unique(v["g"])
    albedos = np.unique(v["albedo"])
    colours = plt.cm.viridis(np.linspace(0, 0.9, albedos.size))
    fig, axes = plt.subplots(4, gs.size, figsize=(4.2 * gs.size, 12), constrained_layout=True, squeeze=False)
    for column, g in enumerate(gs):
        for albedo, colour in zip(albedos, colours):
            sel = np.flatnonzero((v["g"] == g) & (v["albedo"] == albedo))
            sel = sel[np.argsort(v["tau"][sel])]
            tau = v["tau"][sel]
            for row, q in enumerate("RT"):
                ax = axes[row, column]
                ax.plot(tau, v[f"{q}_pov_hemispherical"][sel], "-", color=colour, label=f"albedo {albedo:g}")
                ax.plot(tau, v[f"{q}_ad_hemispherical"][sel], "o", mfc="none", color=colour)
                ax.set_title(f"hemispherical {q}, g {g:g}: POV-Ray (lines), adding-doubling (o)", fontsize=8)
                ax = axes[row + 2, column]
                ax.plot(tau, v[f"{q}_pov_multiple"][sel], "-", color=colour, label=f"albedo {albedo:g}")
                ax.plot(tau, v[f"{q}_pov_single"][sel], ":", color=colour)
                ax.errorbar(tau, v[f"{q}_cycles"][sel], yerr=3 * v[f"{q}_cycles_se"][sel], fmt="x", color=colour)
                ax.set_title(f"nadir {q}, g {g:g}: POV-Ray multiple (-), single (:), Cycles (x)", fontsize=8)
    for ax in axes.ravel():
        ax.set_xscale("log")
        ax.set_xlabel("optical thickness tau")
    axes[0, 0].legend(fontsize=7)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _validate(args, argv) -> int:
    params = validation_grid()
    quality = MediaQuality(intervals=args.intervals, samples=args.samples)
    result = _render(params, quality, args)
    comparison = Comparison(params, result, slab_single_scattering(params))
    worst = comparison.worst()
    run_id = args.run_id or args.default_run_id
    with _run_folder(args.results, run_id) as folder:
        _write_validation_csv(folder / "validation.csv", comparison)
        _plot_validation(folder / "validation.png", comparison)
        (folder / "summary.md").write_text(_validation_summary(comparison, quality))
        outputs = ["validation.csv", "validation.png", "summary.md"]
        write_manifest(folder / "manifest.json", build_manifest(argv, params, quality, result, outputs))
    print(
        f"{len(params)} slabs: worst {worst['quantity']} error is "
        f"{worst['error_over_tolerance']:.3f} of tolerance "
        f"(rendered {worst['rendered']:.6g}, exact {worst['exact']:.6g}); "
        f"{'PASS' if comparison.passed else 'FAIL'}; wrote {args.results / run_id}"
    )
    return 0 if comparison.passed else 1


def _forward(args, argv) -> int:
    params = read_params_csv(args.params)
    quality = MediaQuality(intervals=args.intervals, samples=args.samples)
    result = _render(params, quality, args)
    run_id = args.run_id or args.params.stem
    with _run_folder(args.results, run_id) as folder:
        rows = [
            [*(getattr(params, c)[i] for c in PARAM_COLUMNS), result.reflectance[i], result.transmittance[i]]
            for i in range(len(params))
        ]
        _write_csv(folder / "rt.csv", [*PARAM_COLUMNS, "reflectance", "transmittance"], rows)
        write_manifest(folder / "manifest.json", build_manifest(argv, params, quality, result, ["rt.csv"]))
    print(f"rendered {len(params)} slabs; wrote {args.results / run_id / 'rt.csv'}")
    return 0


def _reproduce(args, argv) -> int:
    """``reproduce``: fit the leaf set, then write figures, tables, summary and manifest in one run folder."""
    from harness.render.forward import ForwardResult
    from harness.fit.reproduce import ReproduceConfig, figures, reproduce, summary, tables, write_surface_figures

    quality = MediaQuality(intervals=args.intervals, samples=args.samples)
    cache = RenderCache(args.cache) if args.cache else None
    try:
        config = ReproduceConfig(
            targets=args.targets, angers_dir=args.angers, leaves=args.leaves, step_nm=args.step,
            wavelength_min=args.wl_min, wavelength_max=args.wl_max, scattering=tuple(args.scattering),
            parameterisations=tuple(args.parameterisation), start=args.start, tol=args.tol,
            max_iterations=args.max_iterations, quality=quality, workers=args.workers, cache=cache,
            surfaces=not args.no_surfaces, lattice_step=tuple(args.lattice_step),
            comparison_targets=args.comparison_targets, degeneracy_starts=args.degeneracy_starts,
            grid_depths=tuple(args.grid_depths) if args.grid_depths else None,
            grid_g=tuple(args.grid_g) if args.grid_g else None, detector=args.detector,
            multiple_model=args.multiple_model, scheduler=args.scheduler,
        )
    except ValueError as err:
        raise InputError(str(err)) from err
    rep = reproduce(config, progress=lambda message: print(message, file=sys.stderr))
    if not rep.runs:
        raise InputError(f"no scattering model could run: {rep.unavailable}")
    run_id = args.run_id or f"reproduce-{rep.targets.source}"
    with _run_folder(args.results, run_id) as folder:
        outputs = []
        for name, (header, rows) in tables(rep).items():
            with (folder / name).open("w", newline="") as stream:
                writer = csv.writer(stream, lineterminator="\n")
                writer.writerow(header)
                writer.writerows([[f"{v:.9g}" if isinstance(v, (float, np.floating)) else v for v in row] for row in rows])
            outputs.append(name)
        import matplotlib.pyplot as plt

        for name, fig in figures(rep).items():
            fig.savefig(folder / name, dpi=110)
            plt.close(fig)
            outputs.append(name)
        outputs += write_surface_figures(rep, folder)
        outputs.append("summary.md")
        (folder / "summary.md").write_text(summary(rep, outputs + ["manifest.json"]))
        leaves = [run.parameterisation.to_leaf(run.fit.x[np.isfinite(run.fit.x).all(1)]) for run in rep.runs]
        params = LeafParams(*(np.concatenate([getattr(p, k) for p in leaves]) for k in PARAM_COLUMNS))
        fitted = ForwardResult(
            np.concatenate([run.fit.reflectance[np.isfinite(run.fit.x).all(1)] for run in rep.runs]),
            np.concatenate([run.fit.transmittance[np.isfinite(run.fit.x).all(1)] for run in rep.runs]),
            rep.all_renders(),
        )
        manifest = build_manifest(argv, params, quality, fitted, outputs)
        manifest["targets"] = {"description": rep.targets.description, "ids": list(rep.targets.ids),
                               "wavelengths_nm": [float(rep.targets.wavelength_nm[0]), float(rep.targets.wavelength_nm[-1]),
                                                  float(config.step_nm)]}
        manifest["unavailable_scattering"] = rep.unavailable
        manifest["packages"].update(package_versions(("prosail", "pyvista", "vtk")))
        write_manifest(folder / "manifest.json", manifest)
    for run in rep.runs:
        rr, rt = run.fit.rmse()
        print(f"{run.label}: RMSE R {rr:.4f}, T {rt:.4f}; {run.wall_s / rep.targets.shape[0]:.2f} s per leaf")
    print(f"wrote {args.results / run_id}")
    return 0


def _render(params, quality, args):
    cache = RenderCache(args.cache) if args.cache else None

    def bar(done, total):
        filled = int(30 * done / total)
        print(f"\rrendering [{'#' * filled}{'.' * (30 - filled)}] {done}/{total}", end="", file=sys.stderr)
        if done == total:
            print(file=sys.stderr)

    return forward(params, quality, cache=cache, workers=args.workers, progress=bar, scheduler=args.scheduler)


@contextmanager
def _run_folder(results: Path, run_id: str):
    """Yield a temporary folder; on success it replaces ``results/run_id`` whole."""
    if not run_id or Path(run_id).name != run_id or run_id.startswith("."):
        raise InputError(f"run id {run_id!r} must be a plain folder name")
    results.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{run_id}-", dir=results))
    try:
        yield staging
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    target = results / run_id
    retired = None
    if target.exists():
        retired = Path(tempfile.mkdtemp(prefix=f".{run_id}-old-", dir=results))
        target.rename(retired / run_id)
    staging.rename(target)
    if retired is not None:
        shutil.rmtree(retired, ignore_errors=True)


def _write_csv(path: Path, header, rows) -> None:
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(header)
        writer.writerows([[f"{v:.9g}" for v in row] for row in rows])


def _write_validation_csv(path: Path, c: Comparison) -> None:
    p = c.params
    rows = zip(
        p.sigma_a, p.sigma_s, p.g, p.thickness, p.optical_thickness,
        c.rendered.reflectance, c.exact.reflectance, c.rendered.transmittance, c.exact.transmittance,
    )
    header = ["sigma_a", "sigma_s", "g", "thickness", "tau", "R_render", "R_exact", "T_render", "T_exact"]
    _write_csv(path, header, rows)


def _validation_summary(c: Comparison, quality: MediaQuality) -> str:
    worst = c.worst()
    r_err = np.abs(c.rendered.reflectance - c.exact.reflectance)
    t_err = np.abs(c.rendered.transmittance - c.exact.transmittance)
    return (
        "# POV-Ray single scattering against the closed form\n\n"
        f"{len(c.params)} slabs, optical thickness {c.params.optical_thickness.min():.3g}-"
        f"{c.params.optical_thickness.max():.3g}, g {c.params.g.min():.2g} to {c.params.g.max():.2g}; "
        f"media method {quality.method}, {quality.intervals} intervals x {quality.samples} samples.\n\n"
        f"Tolerance: max({ABS_TOL:g} absolute, {REL_TOL:.1%} relative).\n\n"
        "| quantity | max abs error | max error / tolerance |\n|---|---|---|\n"
        f"| R | {r_err.max():.3g} | {c.reflectance_ratio.max():.3f} |\n"
        f"| T | {t_err.max():.3g} | {c.transmittance_ratio.max():.3f} |\n\n"
        f"Worst case: {worst['quantity']} of sigma_a={worst['sigma_a']:.4g}, sigma_s={worst['sigma_s']:.4g}, "
        f"g={worst['g']:.2g}: rendered {worst['rendered']:.6g}, exact {worst['exact']:.6g}.\n\n"
        f"Result: {'PASS' if c.passed else 'FAIL'}.\n"
    )


def _plot_validation(path: Path, c: Comparison) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True, sharey=True)
    tau = c.params.optical_thickness
    for name, ax in zip(("reflectance", "transmittance"), axes):
        exact = getattr(c.exact, name)
        signed = (getattr(c.rendered, name) - exact) / np.maximum(ABS_TOL, REL_TOL * np.abs(exact))
        scatter = ax.scatter(tau, signed, c=c.params.g, cmap="coolwarm", s=14, vmin=-0.9, vmax=0.9)
        ax.axhline(1.0, color="k", ls=":", lw=0.8)
        ax.axhline(-1.0, color="k", ls=":", lw=0.8)
        ax.set_xscale("log")
        ax.set_ylim(-1.2, 1.2)
        ax.set_xlabel("optical thickness tau")
        ax.set_title(f"{name}: POV-Ray vs closed form")
    axes[0].set_ylabel(f"(rendered - exact) / max({ABS_TOL:g}, {REL_TOL:.1%} x exact)")
    fig.colorbar(scatter, ax=axes, label="Henyey-Greenstein g")
    fig.savefig(path, dpi=110)
    plt.close(fig)
