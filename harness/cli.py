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
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .cache import RenderCache, default_cache_dir
from .forward import forward
from .manifest import build_manifest, write_manifest
from .params import LeafParams, ParameterError
from .povray import PovrayError
from .scene import MediaQuality
from .single_scattering import slab_single_scattering
from .validation import ABS_TOL, REL_TOL, Comparison, validation_grid

PARAM_COLUMNS = ("sigma_a", "sigma_s", "g", "thickness")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args, list(sys.argv[1:] if argv is None else argv))
    except (ParameterError, PovrayError, InputError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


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
    return parser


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


def read_params_csv(path: Path) -> LeafParams:
    """Parameter sets from a CSV with a header; errors name the file and line."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read: {err}") from err
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if not header:
        raise InputError(f"{path}: empty file")
    header = [h.strip() for h in header]
    missing = [c for c in PARAM_COLUMNS[:3] if c not in header]
    if missing:
        raise InputError(f"{path}:1: missing column(s) {', '.join(missing)}; header is {header}")
    columns = {c: [] for c in PARAM_COLUMNS if c in header}
    for line, row in enumerate(reader, start=2):
        if len(row) != len(header):
            raise InputError(f"{path}:{line}: {len(row)} fields, header has {len(header)}")
        for name in columns:
            cell = row[header.index(name)].strip()
            try:
                columns[name].append(float(cell))
            except ValueError:
                raise InputError(f"{path}:{line}: {name} is not a number: {cell!r}") from None
    if not columns["sigma_a"]:
        raise InputError(f"{path}: no data rows")
    try:
        return LeafParams(**{k: np.array(v) for k, v in columns.items()})
    except ParameterError as err:
        raise InputError(f"{path}: {err} (data row index counts from 0 below the header)") from err


def _render(params, quality, args):
    cache = RenderCache(args.cache) if args.cache else None

    def bar(done, total):
        filled = int(30 * done / total)
        print(f"\rrendering [{'#' * filled}{'.' * (30 - filled)}] {done}/{total}", end="", file=sys.stderr)
        if done == total:
            print(file=sys.stderr)

    return forward(params, quality, cache=cache, workers=args.workers, progress=bar)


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
