"""Command line: ``python -m harness <command>``.

Only this layer touches the layout of ``results/``: each run writes into a
temporary folder beside ``results/<run-id>/`` and renames it into place when
everything is written, so a failed run leaves nothing partial behind.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from harness import __version__
from harness.model.params import ParameterError
from harness.io.params_csv import read_params_csv
from harness.physics.single_scattering import slab_single_scattering
from harness.progress import console, terminal_progress
from harness.render.backend import TaskError
from harness.render.cache import RenderCache, default_cache_dir
from harness.render.forward import forward
from harness.render.povray import PovrayError
from harness.report.forward import write_forward
from harness.report.validation import write_validation
from harness.scene.batch import MediaQuality
from harness.validate.validation import Comparison, validation_grid

__all__ = ["main"]



def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        with console():  # the harness loggers' messages on stderr; progress bars only on a terminal
            return args.run(args, list(sys.argv[1:] if argv is None else argv))
    except (ParameterError, PovrayError, InputError, FileNotFoundError, TaskError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; finished renders are cached, rerun the same command to resume", file=sys.stderr)
        return 130


class InputError(ValueError):
    """A user-supplied file cannot be used."""


#: ``--force``'s help: a rerun replaces its run folder whole, so files put there by hand are refused.
FORCE_HELP = ("replace the run folder even where it holds files its manifest.json does not list "
              "(default: refuse, naming them)")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="povleaf" if Path(sys.argv[0]).name == "povleaf" else "python -m harness",
        description="Leaf reflectance and transmittance with POV-Ray media scenes.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(required=True, metavar="command")

    def common(p):
        p.add_argument("--results", type=Path, default=Path("results"), help="results folder (default: results)")
        p.add_argument("--run-id", help="sub-folder of --results for this run")
        p.add_argument("--force", action="store_true", help=FORCE_HELP)
        p.add_argument("--workers", type=_positive, default=None, help="POV-Ray processes at once (default: CPUs)")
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
        description="Per-wavelength fit of measured (ANGERS, or your own spectra files) or embedded PROSPECT-D leaves "
        "for each scattering model and parameterisation; writes results/reproduce-<targets or first file>/ (PNG, CSV, "
        "summary.md, manifest.json).",
    )
    rep.add_argument("--targets", nargs="+", default=["auto"], metavar="SET_OR_FILE",
                     help="auto (default: ANGERS when its folder is found, else the embedded PROSPECT-D set), "
                     "angers, prospect, or your own spectra files, one leaf each (.csvy spectra_db, .csv/.txt/.dat "
                     "tables with wavelength, R, T columns, .toml)")
    rep.add_argument("--columns", type=_column_names, default=None, metavar="ROLE=HEADER,...",
                     help="with --targets FILE...: header names of a table's columns, as for loop")
    rep.add_argument("--scale", type=float, default=None,
                     help="with --targets FILE...: factor for R and T, e.g. 0.01 for percent (default 1)")
    rep.add_argument("--angers", type=Path, default=None, help="ANGERS folder (default: $ANGERS_DIR or ../shared/data/angers)")
    rep.add_argument("--leaves", type=int, default=28, help="number of leaves of a set (ANGERS: the first by id; "
                     "not used with files)")
    rep.add_argument("--step", type=float, default=5.0, help="wavelength step, nm")
    rep.add_argument("--wl-min", type=float, default=400.0, help="first wavelength, nm")
    rep.add_argument("--wl-max", type=float, default=2300.0, help="last wavelength, nm")
    rep.add_argument("--scattering", nargs="+", default=["single"],
                     help="scattering models: single and/or multiple")
    rep.add_argument("--multiple-model", choices=("table", "render"), default="table",
                     help="multiple scattering: table = interpolate a 19 tau x 33 albedo x 10 g table read from the "
                     "rendered orders of 19 x 10 conservative slabs (rendered once, then cached); render = every "
                     "evaluation (1-3 s each on 2 cores)")
    rep.add_argument("--detector", choices=("nadir", "hemispherical"), default="nadir",
                     help="nadir: HyperBlend's cameras; hemispherical: an integrating sphere (multiple scattering only)")
    rep.add_argument("--grid-depths", type=float, nargs="+", default=None, help="optical depths of the start grid")
    rep.add_argument("--grid-g", type=float, nargs="+", default=None, help="asymmetries of the start grid")
    rep.add_argument("--parameterisation", nargs="+", default=["hyperblend", "physical"], help="parameterisations")
    rep.add_argument("--start", choices=("grid", "polynomial"), default="grid", help="starting points")
    rep.add_argument("--search", choices=("renders", "closed-form"), default="renders",
                     help="single scattering's fits: renders = every iteration rendered (HyperBlend's way); "
                     "closed-form = searched on the closed-form single scattering and corrected by a few renders "
                     "(output space mapping, about 8x faster at 1 nm; every reported R, T is a render's)")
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
        "multiple scattering, compare with adding-doubling (hemispherical and nadir) and with Cycles (nadir); "
        "with --faces, leaves with dielectric faces (slabs and two layers; hemispherical) against "
        "iadpython's Fresnel boundaries and Cycles' Glass BSDF.",
    )
    crossval.add_argument("--fast", action="store_true", help="the 8-slab subset of the test command "
                          "(with --faces: 2 slabs and 2 equal layers)")
    crossval.add_argument("--faces", action="store_true",
                          help="leaves with dielectric faces (n 1-1.55; slabs and two layers), hemispherical: "
                          "POV-Ray's faces as geometry and Cycles' Glass BSDF against iadpython's Fresnel "
                          "boundaries and the exact adding of layers (run id crossval-faces)")
    crossval.add_argument("--cycles-samples", type=_positive, default=None,
                          help="Cycles paths per value (default 65536; with --faces 262144)")
    common(crossval)
    crossval.set_defaults(run=_crossval, default_run_id="crossval")
    loop = sub.add_parser(
        "loop",
        help="closed loop on measured leaves: fit, diagnose, add effects; report against PROSPECT-D",
        description="For each leaf (spectra files, or --angers DIR --leaves N): fit the single-scattering "
        "baseline, run the closed loop from multiple scattering + sphere detection (harness.loop.closed_loop), invert "
        "PROSPECT-D on the same points; writes results/<run-id>/ (report.md, CSV tables, PNG figures, manifest.json).",
    )
    loop.add_argument("spectra", nargs="*", type=Path, help="spectra files (.csvy spectra_db, .csv/.txt/.dat "
                      "tables with wavelength, R, T columns, .toml)")
    loop.add_argument("--columns", type=_column_names, default=None, metavar="ROLE=HEADER,...",
                      help="header names of a table's columns, e.g. wavelength_nm=Wave,reflectance=Rleaf,"
                      "transmittance=Tleaf (default: the usual spellings, harness.io.spectra.COLUMN_ALIASES)")
    loop.add_argument("--scale", type=float, default=None, help="factor for R and T of the spectra files, "
                      "e.g. 0.01 for percent (default 1: fractions)")
    loop.add_argument("--angers", type=Path, default=None, help="ANGERS folder (metadata.csvy, spectra/)")
    loop.add_argument("--leaves", type=int, default=40, help="with --angers: this many leaves, every k-th by id")
    loop.add_argument("--step", type=float, default=5.0, help="wavelength step, nm (default 5)")
    loop.add_argument("--wl-min", type=float, default=400.0, help="first wavelength, nm")
    loop.add_argument("--wl-max", type=float, default=2450.0, help="last wavelength, nm")
    loop.add_argument("--cv-blocks", type=int, default=5, help="blocked-CV folds (0: BIC only)")
    loop.add_argument("--candidates", nargs="+", default=None, help="effects the loop may add "
                      "(default surface bandpass two_layer)")
    loop.add_argument("--no-anchor", action="store_true", help="skip the PROSPECT-D inversion")
    loop.add_argument("--calibrated-retrieval", action=argparse.BooleanOptionalAction, default=True,
                      help="(default on) also retrieve Cab, Car, EWT and LMA with the two-layer slab and the package's calibrated "
                      "coefficients (python -m harness calibrate; LMA from a refit on 1700-2400 nm; better than "
                      "PROSPECT-D's whole-spectrum inversion on held-out ANGERS species): two more fits per leaf, "
                      "a row of the retrieval table and columns "
                      "<quantity>_calibrated in leaves.csv")
    loop.add_argument("--engine", choices=("povray", "adding-doubling"), default="adding-doubling",
                      help="multiple-scattering slab engine: adding-doubling = iadpython's exact solution, "
                      "tabulated (default: the engine results/loop-generalisation validates the loop with; "
                      "its tables take about 45 s the first time); povray = tables of POV-Ray renders (cached; "
                      "within 0.004 of adding-doubling; for free-g 11 values of g, about 30 min on 2 cores "
                      "the first time)")
    loop.add_argument("--model", choices=("fixed-g", "free-g"), default="free-g",
                      help="leaf model: free-g (default) = g and the index scale fitted per leaf, a BIC that does "
                      "not change with the sampling step, the exact faces (with --engine adding-doubling) and a "
                      "pile of plates as candidates: on leaves from other engines and instruments it holds where "
                      "fixed-g does not (results/loop-generalisation); fixed-g = g 0.5 and PROSPECT-D's "
                      "refractive index, the model first developed on ANGERS, about 4x faster a leaf")
    loop.add_argument("--cache", type=Path, default=None, help="render cache folder (default: $POVLEAF_CACHE "
                      "or ~/.cache/povleaf)")
    loop.add_argument("--jobs", type=_positive, default=1, help="leaves at once: Dask worker processes on this machine "
                      "(default 1: in this process)")
    loop.add_argument("--scheduler", metavar="ADDRESS", default=None,
                      help="Dask scheduler to fit the leaves on, e.g. tcp://host:8786 (default: $POVLEAF_SCHEDULER)")
    loop.add_argument("--results", type=Path, default=Path("results"), help="results folder (default: results)")
    loop.add_argument("--run-id", help="sub-folder of --results (default: loop-angers or loop-<first file stem>)")
    loop.add_argument("--force", action="store_true", help=FORCE_HELP)
    loop.set_defaults(run=_loop, default_run_id=None)
    gen = sub.add_parser(
        "generalise",
        help="the closed loop on synthetic leaves from independent engines and on resampled/smoothed leaves",
        description="Run synthetic leaves from iadpython and prosail (harness.validate.synthetic_leaves) through "
        "the closed loop with each --models entry, score false claims, detections and verdicts, and check that "
        "one leaf at 1-10 nm and after 2-10 nm bandpasses gets the same effects and verdict; with --angers, "
        "also the leave-species-out retrieval beside PROSPECT-D.  Writes results/loop-generalisation/.")
    gen.add_argument("--models", nargs="+", choices=("fixed-g", "free-g"), default=["fixed-g", "free-g"],
                     help="leaf models to score (default both)")
    gen.add_argument("--nulls", type=_positive, default=40, help="null cases (default 40)")
    gen.add_argument("--in-library", type=_positive, default=36, help="cases with in-library effects (default 36)")
    gen.add_argument("--out-of-library", type=_positive, default=36,
                     help="cases with effects outside the library (default 36)")
    gen.add_argument("--seed", type=int, default=0, help="seed of the synthetic suite (default 0)")
    gen.add_argument("--angers", type=Path, default=None, help="ANGERS folder: its leaves for the sampling and "
                     "smoothing check (default: synthetic iadpython leaves at 1 nm)")
    gen.add_argument("--stability-leaves", type=_positive, default=3, help="leaves in the sampling/smoothing "
                     "check (default 3)")
    gen.add_argument("--retrieval-cv", action=argparse.BooleanOptionalAction, default=None,
                     help="with --angers: also the leave-species-out retrieval of Cab, Car, EWT and LMA beside "
                     "PROSPECT-D (the calibrated slab, coefficients recalibrated on the training folds only; "
                     "default on when --angers is given)")
    gen.add_argument("--cv-step", type=_positive, default=10, help="wavelength step of the leave-species-out "
                     "retrieval, whole nm (default 10, the shipped table's grid)")
    gen.add_argument("--cv-iterations", type=_positive, default=1, help="calibration passes per fold (default 1)")
    gen.add_argument("--engine", choices=("povray", "adding-doubling"), default="adding-doubling",
                     help="multiple-scattering slab engine (default adding-doubling)")
    gen.add_argument("--jobs", type=_positive, default=1, help="leaves at once: Dask worker processes")
    gen.add_argument("--results", type=Path, default=Path("results"), help="results folder (default: results)")
    gen.add_argument("--run-id", default="loop-generalisation", help="sub-folder of --results")
    gen.add_argument("--force", action="store_true", help=FORCE_HELP)
    gen.set_defaults(run=_generalise, default_run_id="loop-generalisation")
    page = sub.add_parser(
        "report-html",
        help="rebuild a run folder's index.html from its files (no rerun)",
        description="Write index.html into each run folder: its manifest, markdown reports, figures "
        "(embedded), tables, surface viewers and exports, self-contained.",
    )
    page.add_argument("folders", type=Path, nargs="+", metavar="RUN_FOLDER", help="run folders, e.g. results/validation")
    page.set_defaults(run=_report_html, default_run_id=None)
    _export_commands(sub)
    _calibrate_command(sub)
    return parser


def _report_html(args, argv) -> int:
    """``report-html``: index.html of each run folder, from the files already there."""
    from harness.report.html import write_index_html

    for folder in args.folders:
        try:
            print(f"wrote {write_index_html(folder)}")
        except ValueError as err:
            raise InputError(str(err)) from err
    return 0


def _crossval(args, argv) -> int:
    from harness.render.multiple_scattering import OrdersQuality
    from harness.report.crossval import write_crossval
    from harness.validate.cross_validation import cross_validate, crossval_grid

    quality = OrdersQuality(media=MediaQuality(intervals=args.intervals, samples=args.samples))
    cache = RenderCache(args.cache) if args.cache else None
    run_id = args.run_id or (args.default_run_id + ("-faces" if args.faces else "") + ("-fast" if args.fast else ""))
    _refuse_foreign_files(args.results, run_id, args.force)  # before the renders, not after
    if args.faces:
        from harness.report.crossval import write_faces_crossval
        from harness.validate.faces_cross_validation import cross_validate_faces, faces_grid

        groups = faces_grid(fast=args.fast)
        cv = cross_validate_faces(groups, quality=quality, cache=cache, cycles_samples=args.cycles_samples or 2**18)
        params = cv.values["tau"]
        with _run_folder(args.results, run_id, force=args.force) as folder:
            write_faces_crossval(folder, cv, quality, argv)
    else:
        params = crossval_grid(fast=args.fast)
        cv = cross_validate(params, quality=quality, cache=cache, cycles_samples=args.cycles_samples or 65536,
                            progress=terminal_progress())
        with _run_folder(args.results, run_id, force=args.force) as folder:
            write_crossval(folder, cv, quality, argv, params)
    print(f"{len(params)} {'leaves' if args.faces else 'slabs'}: {'PASS' if cv.passed else 'FAIL'}; wrote {args.results / run_id}")
    return 0 if cv.passed else 1


def _column_names(text: str) -> dict[str, str]:
    """``--columns``: ``role=header,...`` -> {role: header} (roles checked by the reader)."""
    pairs = [item.split("=", 1) for item in text.split(",") if item.strip()]
    if not pairs or any(len(pair) != 2 for pair in pairs):
        raise argparse.ArgumentTypeError(f"expected ROLE=HEADER[,ROLE=HEADER...], got {text!r}")
    return {role.strip(): header.strip() for role, header in pairs}


def _loop(args, argv) -> int:
    """``loop``: the closed loop per leaf, then report.md, tables, figures and manifest in one run folder."""
    from harness.loop.runner import LeafInput, LoopConfig, every_kth, loop_engine, run_leaves
    from harness.report.loop import write_loop_report
    from harness.io.spectra import SpectraError, read_angers, read_spectra

    try:
        config = LoopConfig(step_nm=args.step, wl_min=args.wl_min, wl_max=args.wl_max, cv_blocks=args.cv_blocks,
                            anchor=not args.no_anchor, engine=args.engine, model=args.model,
                            calibrated_retrieval=args.calibrated_retrieval,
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
            # no range: an instrument's 350-400 nm or 2450-2500 nm are read and left out of the fit
            spectra = [read_spectra(p, columns=args.columns, scale=args.scale)
                       for p in args.spectra]
            source = ", ".join(p.name for p in args.spectra)
        else:
            raise InputError("no leaves: give spectra files or --angers DIR")
        leaves = [LeafInput.from_spectra(s) for s in spectra]
        run_id = args.run_id or ("loop-angers" if args.angers is not None else f"loop-{args.spectra[0].stem}")
        _refuse_foreign_files(args.results, run_id, args.force)  # before the fits, not after
        start = time.perf_counter()
        if args.spectra and config.model == "fixed-g":
            print("note: the fixed-g model (g 0.5, PROSPECT-D's index and coefficients) was developed on ANGERS; "
                  "for leaves from other instruments, species or engines keep the default --model free-g "
                  "(results/loop-generalisation: false claims on null leaves 0% with free-g, 68% with fixed-g)",
                  file=sys.stderr)
        if config.engine == "povray":
            tables = "g 0.5, about 3 min" if config.model == "fixed-g" else "11 values of g, about 30 min"
            print(f"POV-Ray slab tables (multiple scattering, integrating sphere, {tables} on 2 cores the first "
                  "time): rendering what the render cache lacks...", file=sys.stderr)
        engine = loop_engine(config.engine, config.model, cache=RenderCache(args.cache) if args.cache else None,
                             scheduler=args.scheduler)
        results = run_leaves(leaves, config, workers=args.jobs, scheduler=args.scheduler, engine=engine,
                             progress=terminal_progress())
    except (SpectraError, ValueError) as err:
        raise InputError(str(err)) from err
    wall = time.perf_counter() - start
    with _run_folder(args.results, run_id, force=args.force) as folder:
        write_loop_report(folder, results, config, source=source, argv=argv,
                          inputs=[str(p) for p in args.spectra] or [str(args.angers)], wall_seconds=wall,
                          workers=args.jobs, engine=engine)
    for r in results:
        print(f"{r.leaf.sample_id}: added {', '.join(r.loop.added) or 'nothing'}", file=sys.stderr)
    print(f"{len(results)} leaves; wrote {args.results / run_id}")
    return 0


def _positive(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _generalise(args, argv) -> int:
    """``generalise``: synthetic suites and the sampling/smoothing check through the loop, one report."""
    from harness.io.spectra import read_angers
    from harness.loop.generalisation import case_input, score_case, stability_variants, synthetic_stability_leaves
    from harness.loop.runner import LeafInput, LoopConfig, every_kth, loop_engine, run_leaves
    from harness.report.generalisation import write_generalisation
    from harness.validate.synthetic_leaves import suite

    retrieval_cv = args.angers is not None if args.retrieval_cv is None else args.retrieval_cv
    if retrieval_cv and args.angers is None:
        raise InputError("--retrieval-cv needs --angers DIR (its leaves and their measured biochemistry)")
    # read and checked before the loops run (an hour), not after
    cv_leaves = _angers_training_set(args.angers, None, float(args.cv_step)) if retrieval_cv else None
    _refuse_foreign_files(args.results, args.run_id, args.force)  # before the fits, not after
    start = time.perf_counter()
    cases = suite(seed=args.seed, n_null=args.nulls, n_in_library=args.in_library,
                  n_out_of_library=args.out_of_library)
    if args.angers is not None:
        spectra = read_angers(args.angers)
        ids = every_kth([s.sample_id for s in spectra], args.stability_leaves)
        base_leaves = [LeafInput.from_spectra(s) for s in spectra if s.sample_id in ids]
        source = f"{len(base_leaves)} ANGERS leaves ({', '.join(ids)})"
    else:
        base_leaves = synthetic_stability_leaves(args.stability_leaves, args.seed)
        source = f"{len(base_leaves)} synthetic iadpython leaves at 1 nm (noise 0.001)"
    variants = [(label, leaf) for leaf in base_leaves for label, leaf in stability_variants(leaf)]
    # the synthetic leaves are made with PROSPECT-D's coefficients: no calibrated retrieval
    config_of = {m: LoopConfig(step_nm=5.0, engine=args.engine, model=m, calibrated_retrieval=False)
                 for m in args.models}
    outcomes, stability = {}, {}
    for model in args.models:
        engine = loop_engine(args.engine, model)
        results = run_leaves([case_input(c) for c in cases], config_of[model], workers=args.jobs, engine=engine,
                             progress=terminal_progress())
        outcomes[model] = [score_case(c, r) for c, r in zip(cases, results)]
        fine = LoopConfig(step_nm=1.0, engine=args.engine, model=model, anchor=False, calibrated_retrieval=False)
        runs = run_leaves([leaf for _, leaf in variants], fine, workers=args.jobs, engine=engine,
                          progress=terminal_progress())
        stability[model] = [(label, r) for (label, _), r in zip(variants, runs)]
    cv = None
    if retrieval_cv:
        cv = _species_cv(*cv_leaves, iterations=args.cv_iterations, jobs=args.jobs)
    wall = time.perf_counter() - start
    with _run_folder(args.results, args.run_id, force=args.force) as folder:
        write_generalisation(folder, outcomes, stability, config=config_of[args.models[0]], argv=argv,
                             seed=args.seed, wall_seconds=wall, workers=args.jobs, stability_source=source,
                             retrieval_cv=cv, cv_step_nm=float(args.cv_step))
    print(f"{len(cases)} cases x {len(args.models)} models, {len(variants)} stability runs; "
          f"wrote {args.results / args.run_id}")
    return 0


def _validate(args, argv) -> int:
    params = validation_grid()
    quality = MediaQuality(intervals=args.intervals, samples=args.samples)
    result = _render(params, quality, args)
    comparison = Comparison(params, result, slab_single_scattering(params))
    worst = comparison.worst()
    run_id = args.run_id or args.default_run_id
    with _run_folder(args.results, run_id, force=args.force) as folder:
        write_validation(folder, comparison, quality, argv)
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
    with _run_folder(args.results, run_id, force=args.force) as folder:
        write_forward(folder, params, quality, result, argv)
    print(f"rendered {len(params)} slabs; wrote {args.results / run_id / 'rt.csv'}")
    return 0


def _reproduce(args, argv) -> int:
    """``reproduce``: fit the leaf set, then write figures, tables, summary and manifest in one run folder."""
    from harness.fit.reproduce import ReproduceConfig, load_targets, reproduce
    from harness.report.reproduce import write_reproduction

    quality = MediaQuality(intervals=args.intervals, samples=args.samples)
    cache = RenderCache(args.cache) if args.cache else None
    target_set, files = _target_choice(args.targets)
    try:
        config = ReproduceConfig(
            targets=target_set, target_files=files, columns=args.columns, scale=args.scale, angers_dir=args.angers,
            leaves=args.leaves, step_nm=args.step,
            wavelength_min=args.wl_min, wavelength_max=args.wl_max, scattering=tuple(args.scattering),
            parameterisations=tuple(args.parameterisation), start=args.start, search=args.search, tol=args.tol,
            max_iterations=args.max_iterations, quality=quality, workers=args.workers, cache=cache,
            surfaces=not args.no_surfaces, lattice_step=tuple(args.lattice_step),
            comparison_targets=args.comparison_targets, degeneracy_starts=args.degeneracy_starts,
            grid_depths=tuple(args.grid_depths) if args.grid_depths else None,
            grid_g=tuple(args.grid_g) if args.grid_g else None, detector=args.detector,
            multiple_model=args.multiple_model, scheduler=args.scheduler,
        )
        targets = load_targets(config)  # every file read and checked before anything renders
    except ValueError as err:  # SpectraError included
        raise InputError(str(err)) from err
    run_id = args.run_id or (f"reproduce-{files[0].stem}" if files else f"reproduce-{targets.source}")
    _refuse_foreign_files(args.results, run_id, args.force)  # before the fits, not after
    rep = reproduce(config, targets=targets, progress=terminal_progress())
    if not rep.runs:
        raise InputError(f"no scattering model could run: {rep.unavailable}")
    with _run_folder(args.results, run_id, force=args.force) as folder:
        write_reproduction(folder, rep, argv)
    for run in rep.runs:
        rr, rt = run.fit.rmse()
        print(f"{run.label}: RMSE R {rr:.4f}, T {rt:.4f}; {run.wall_s / rep.targets.shape[0]:.2f} s per leaf")
    print(f"wrote {args.results / run_id}")
    return 0


def _target_choice(values: list[str]) -> tuple[str, tuple[Path, ...]]:
    """``reproduce --targets``: one set name, or spectra files (a file called like a set: ``./auto``)."""
    from harness.fit.reproduce import TARGET_SETS

    names = tuple(t for t in TARGET_SETS if t != "files")
    if len(values) == 1 and values[0] in names:
        return values[0], ()
    named = [v for v in values if v in names]
    if named:
        raise InputError(f"--targets takes one of {', '.join(names)} or spectra files, not both (got {' '.join(values)})")
    return "files", tuple(Path(v) for v in values)


def _render(params, quality, args):
    cache = RenderCache(args.cache) if args.cache else None
    return forward(params, quality, cache=cache, workers=args.workers, progress=terminal_progress(),
                   scheduler=args.scheduler)


def _refuse_foreign_files(results: Path, run_id: str, force: bool) -> None:
    """Refuse a run id that is not a plain folder name, and to replace ``results/run_id`` while it
    holds anything its own manifest does not list (:func:`harness.report.manifest.harness_files`),
    unless ``force``."""
    from harness.report.manifest import harness_files

    if not run_id or Path(run_id).name != run_id or run_id.startswith("."):
        raise InputError(f"run id {run_id!r} must be a plain folder name")
    target = results / run_id
    if force or not target.exists() and not target.is_symlink():
        return
    if not target.is_dir() or target.is_symlink():
        raise InputError(f"{target} exists and is not a run folder; move it away or rerun with --force to replace it")
    known = harness_files(target)
    why = "" if known is not None else " (no readable manifest.json there lists what a run wrote)"
    foreign = sorted(p.name + ("/" if p.is_dir() else "") for p in target.iterdir() if p.name not in (known or ()))
    if foreign:
        shown = ", ".join(foreign[:20]) + (f" and {len(foreign) - 20} more" if len(foreign) > 20 else "")
        raise InputError(f"{target} holds files the harness did not write{why}: {shown}; nothing was written. "
                         "Move them away, choose another --run-id, or rerun with --force to replace the folder whole")


@contextmanager
def _run_folder(results: Path, run_id: str, force: bool = False):
    """Yield a temporary folder; on success it replaces ``results/run_id`` whole.

    An existing ``results/run_id`` holding files that its manifest does not list (a user's
    notes, say) is refused before anything is written (:func:`_refuse_foreign_files`), unless ``force``.
    """
    _refuse_foreign_files(results, run_id, force)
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


# --------------------------------------------------------------------------- export / render-scene

def _export_commands(sub) -> None:
    """The ``export`` and ``render-scene`` subcommands."""
    from harness.report.export import EXPORT_WAVELENGTHS_NM

    exp = sub.add_parser(
        "export",
        help="write a fitted leaf of a loop run as a self-contained POV-Ray scene folder",
        description="Read leaf LEAF of a loop run folder's leaves.csv (or, with --example, the built-in synthetic "
        "leaf) and write leaf.pov, its includes, bands.inc, leaf.ini, leaf.json and README.md into --out "
        "(default RUN/exports/LEAF/).  Render it with plain `povray leaf.ini`, or in full with render-scene.")
    exp.add_argument("run_folder", type=Path, nargs="?", metavar="RUN", help="loop run folder (holds leaves.csv)")
    exp.add_argument("leaf", nargs="?", help="leaf id (the leaves.csv 'leaf' column)")
    exp.add_argument("--out", type=Path, default=None, help="folder to write (replaced whole if it exists)")
    exp.add_argument("--wavelengths", type=float, nargs="+", default=list(EXPORT_WAVELENGTHS_NM), metavar="NM",
                     help="wavelengths of the spectrum, nm (default 400-2400 every 100)")
    exp.add_argument("--example", action="store_true",
                     help="export the built-in synthetic leaf (harness.loop.scene_render.EXAMPLE_LEAF) instead")
    exp.add_argument("--force", action="store_true",
                     help="replace --out even where it holds files the export did not write (renders, rt.csv)")
    exp.set_defaults(run=_export, default_run_id=None)
    ren = sub.add_parser(
        "render-scene",
        help="render an exported leaf folder with every order of scattering and its effects: rt.csv",
        description="Read FOLDER/leaf.json, render its bands with POV-Ray's successive orders (integrating "
        "sphere), apply the effects after the slab as the closed loop does, and write rt.csv "
        "(wavelength_nm, R, T).")
    ren.add_argument("folder", type=Path, help="an exported leaf folder")
    ren.add_argument("--out", type=Path, default=None, help="CSV to write (default FOLDER/rt.csv)")
    ren.add_argument("--cache", type=Path, default=None, help=f"render cache (default: {default_cache_dir()})")
    ren.add_argument("--geometry", action="store_true",
                     help="draw the faces (surface, dielectric_faces) and the layers (two_layer) as POV-Ray geometry "
                     "instead of the loop's formulas after the slab; writes FOLDER/rt_geometry.csv")
    ren.set_defaults(run=_render_scene, default_run_id=None)


def _export(args, argv) -> int:
    """``export``: one leaf of a loop run (or the synthetic example) into a scene folder."""
    import csv

    from harness.loop.scene_render import EXAMPLE_LEAF, fitted_leaf_from_row
    from harness.report.export import write_export
    from harness.scene.export import ExportError

    try:
        if args.example:
            if args.run_folder is not None or args.out is None:
                raise InputError("--example takes no RUN or LEAF, and needs --out")
            leaf_id, leaf = EXAMPLE_LEAF["leaf_id"], EXAMPLE_LEAF["leaf"]
            effects, params = EXAMPLE_LEAF["effects"], EXAMPLE_LEAF["effect_params"]
            source = "the synthetic example leaf harness.loop.scene_render.EXAMPLE_LEAF (no measured data)"
        else:
            if args.run_folder is None or args.leaf is None:
                raise InputError("give a loop run folder and a leaf id (or --example --out DIR)")
            table = args.run_folder / "leaves.csv"
            if not table.is_file():
                raise InputError(f"{args.run_folder}: no leaves.csv here (expected a loop run folder)")
            with table.open(newline="") as stream:
                rows = [row for row in csv.DictReader(stream) if row.get("leaf") == args.leaf]
            if not rows:
                raise InputError(f"leaf {args.leaf!r} is not in {table}")
            leaf_id, leaf, effects, params = fitted_leaf_from_row(rows[0])
            source = f"leaf {leaf_id} of the loop run {args.run_folder.name} (leaves.csv: parameters rounded as stored)"
        out = args.out or args.run_folder / "exports" / leaf_id
        with _run_folder(out.parent, out.name, force=args.force) as folder:
            written = write_export(folder, leaf_id, leaf, effects, params, args.wavelengths, argv=argv,
                                   source=source)
    except ExportError as err:
        raise InputError(str(err)) from err
    print(f"leaf {leaf_id}: wrote {len(written)} files into {out}; render with: cd {out} && povray leaf.ini")
    return 0


def _render_scene(args, argv) -> int:
    """``render-scene``: an exported folder in full (every order, the effects), rt.csv."""
    from harness.loop.scene_render import render_scene, render_scene_geometry
    from harness.render.slab_table import PovraySlabModel
    from harness.report.tables import write_csv
    from harness.scene.export import ExportError

    try:
        if args.geometry:
            rendering = render_scene_geometry(args.folder, cache=RenderCache(args.cache) if args.cache else None)
        else:
            engine = PovraySlabModel(forward_kwargs={"cache": RenderCache(args.cache)} if args.cache else {})
            rendering = render_scene(args.folder, engine=engine)
    except ExportError as err:
        raise InputError(str(err)) from err
    out = args.out or args.folder / ("rt_geometry.csv" if args.geometry else "rt.csv")
    write_csv(out, ["wavelength_nm", "R", "T"], [[float(w), float(r), float(t)] for w, r, t in zip(
        rendering.wavelength_nm, rendering.reflectance, rendering.transmittance)])
    diff = rendering.model_difference()
    print(f"{rendering.slabs} slabs rendered in {rendering.seconds:.0f} s; wrote {out}"
          + (f"; largest |rendered - modelled|: R {diff[0]:.4f}, T {diff[1]:.4f}" if diff else ""))
    return 0


# --------------------------------------------------------------------------- calibrate

def _calibrate_command(sub) -> None:
    """The ``calibrate`` subcommand: leave-species-out calibration of the slab's coefficients."""
    cal = sub.add_parser(
        "calibrate",
        help="recalibrate the slab's specific absorption coefficients on ANGERS, leave-species-out, beside PROSPECT-D",
        description="Leave-species-out folds of the ANGERS leaves: per fold recalibrate K (chlorophyll, carotenoids, "
        "water, dry matter) for the slab model on the other folds, retrieve Cab, Car, EWT, LMA of the held-out leaves "
        "with those coefficients, with PROSPECT-D's and with PROSPECT-D itself; then calibrate on every leaf and write "
        "the package's coefficient table.  Writes results/retrieval-species-cv/.")
    cal.add_argument("--angers", type=Path, required=True, help="ANGERS folder (metadata.csvy, spectra/)")
    cal.add_argument("--step", type=_positive, default=5, help="wavelength step, whole nm (default 5)")
    cal.add_argument("--iterations", type=_positive, default=2, help="calibration passes (default 2)")
    cal.add_argument("--leaves", type=_positive, default=None, help="only this many leaves, every k-th by id "
                     "(default all; a smaller set does not write the package's table unless --table is given)")
    cal.add_argument("--jobs", type=_positive, default=1, help="leaves at once: Dask worker processes (default 1)")
    cal.add_argument("--table", type=Path, default=None, help="where to write the all-leaves coefficient table "
                     "(default: the package's current table, harness.model.prospect_coefficients.SLAB_TABLE, "
                     "when every leaf is used)")
    cal.add_argument("--results", type=Path, default=Path("results"), help="results folder (default: results)")
    cal.add_argument("--run-id", default="retrieval-species-cv", help="sub-folder of --results")
    cal.add_argument("--force", action="store_true", help=FORCE_HELP)
    cal.set_defaults(run=_calibrate, default_run_id="retrieval-species-cv")


def _angers_training_set(angers: Path, count: int | None, step_nm: float):
    """(training leaves, species) of an ANGERS folder: all leaves, or every k-th by id to ``count``,
    at every ``step_nm``-th nm of 400-2450 nm; bad input as InputError."""
    from harness.io.spectra import SpectraError, read_angers
    from harness.loop.runner import every_kth
    from harness.loop.species_cv import training_set

    if not (angers / "metadata.csvy").is_file():
        raise InputError(f"{angers}: no metadata.csvy here (expected an ANGERS folder)")
    ids = sorted(p.stem for p in (angers / "spectra").glob("*.csvy"))
    if count is not None:
        ids = every_kth(ids, count)
    try:
        return training_set(read_angers(angers, ids, wavelength_range_nm=(400.0, 2450.0)), step_nm)
    except (SpectraError, ValueError) as err:
        raise InputError(str(err)) from err


def _species_cv(leaves, species, *, iterations: int, jobs: int):
    """:func:`harness.loop.species_cv.species_cv` on ``jobs`` Dask worker processes (1: this process)."""
    from harness.loop.species_cv import species_cv
    from harness.render.backend import get_backend

    with get_backend(None, jobs, threads=1, cluster=jobs > 1) as backend:
        return species_cv(leaves, species, iterations=iterations, backend=backend, progress=terminal_progress())


def _calibrate(args, argv) -> int:
    """``calibrate``: folds, calibrations, retrievals, report, and the all-leaves table."""
    from harness.model import prospect_coefficients
    from harness.report.species_cv import coefficient_table_text, write_species_cv

    leaves, species = _angers_training_set(args.angers, args.leaves, float(args.step))
    _refuse_foreign_files(args.results, args.run_id, args.force)
    table = args.table
    if table is None and args.leaves is None:
        table = Path(prospect_coefficients.__file__).resolve().parents[1] / prospect_coefficients.SLAB_TABLE
    start = time.perf_counter()
    cv = _species_cv(leaves, species, iterations=args.iterations, jobs=args.jobs)
    wall = time.perf_counter() - start
    source = f"ANGERS ({args.angers.name}/, {len(leaves)} leaves, {len(set(species))} species)"
    with _run_folder(args.results, args.run_id, force=args.force) as folder:
        write_species_cv(folder, cv, argv=argv, step_nm=float(args.step), source=source, wall_seconds=wall,
                         workers=args.jobs)
    if table is not None:
        table.parent.mkdir(parents=True, exist_ok=True)
        table.write_text(coefficient_table_text(cv.full, command="python -m harness " + " ".join(argv),
                                                training=f"all {len(leaves)} leaves of {source}"), encoding="utf-8")
        print(f"wrote {table}")
    print(f"{len(cv.leaves)} held-out leaves in {len(cv.folds)} folds, {wall:.0f} s; wrote {args.results / args.run_id}")
    return 0
