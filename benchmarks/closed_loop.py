"""The constrained (biochemistry) fit and the closed loop: one leaf, and a whole leaf set.

Run: python benchmarks/closed_loop.py [--angers DIR] [--leaf ID] [--repeats 3]   # one leaf
     python benchmarks/closed_loop.py --angers DIR --set [--leaves N] [--jobs 2]  # the set

One leaf (default: the embedded PROSPECT-D leaf; ``--angers`` and ``--leaf`` pick an
ANGERS one), 400-2450 nm: medians over repeats of the wall time and model
evaluations of the constrained fit (``harness.loop.closed_loop.fit_leaf``: six
concentrations and a scattering depth, multiple scattering from ``--engine``
(POV-Ray's rendered slab table by default), sphere detection) at
1 nm and at 5 nm, of the whole loop on that leaf at 5 nm
(``harness.loop.runner.analyse_leaf``: baseline, loop with cross-validation,
PROSPECT-D anchor), and of the PROSPECT-D inversion alone.

``--set``: every leaf of the ANGERS folder (or ``--leaves`` of them, every k-th by
id) through the command ``python -m harness loop --angers DIR --leaves N --jobs J``
run in this process (``--jobs`` Dask worker processes), which writes its report
under ``--results`` (default: a temporary folder).  Printed: wall time, seconds
per leaf, peak RSS (this process and its workers).

The slab table is built (or read from the render cache) on first use in each
process: before the one-leaf timings, inside the set's.  Not a timed test: the target on a 2-core machine is 10 minutes for
the whole ANGERS set.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from peak_memory import PeakMemory  # noqa: E402

from harness.model.biochemistry import LeafBiochemistry, slab_from_depths  # noqa: E402
from harness.loop.closed_loop import fit_leaf  # noqa: E402
from harness.physics.slab_table import AddingDoublingTable  # noqa: E402
from harness.loop.runner import BASE_EFFECTS, LeafInput, LoopConfig, analyse_leaf, loop_engine, select_wavelengths  # noqa: E402
from harness.fit.prospect_anchor import invert_prospect  # noqa: E402
from harness.io.spectra import read_angers  # noqa: E402


def load_leaf(args) -> LeafInput:
    if args.angers:
        ids = [args.leaf] if args.leaf else None
        return LeafInput.from_spectra(read_angers(args.angers, ids, wavelength_range_nm=(400.0, 2500.0))[0])
    from harness.io.prospect_targets import prospect_leaf

    return LeafInput.from_spectra(prospect_leaf())


def on_grid(leaf: LeafInput, step_nm: float):
    config = LoopConfig(step_nm=step_nm)
    use = select_wavelengths(leaf.wavelength_nm, config) & np.isfinite(leaf.reflectance) & np.isfinite(
        leaf.transmittance)
    return leaf.wavelength_nm[use], leaf.reflectance[use], leaf.transmittance[use]


def one_leaf(args) -> None:
    leaf = load_leaf(args)
    print(f"# closed loop, one leaf: {leaf.sample_id}; {platform.platform()}, {os.cpu_count()} CPUs; "
          f"medians of {args.repeats}\n")
    rows = []

    def timed(label, fn):
        walls, evals, peaks, detail = [], [], [], ""
        for _ in range(args.repeats):
            with PeakMemory() as memory:
                start = time.perf_counter()
                out = fn()
                walls.append(time.perf_counter() - start)
            peaks.append(memory.peak_mib)
            evals.append(getattr(out, "evaluations", float("nan")))
            detail = describe(out)
        rows.append((label, statistics.median(walls), min(walls), max(walls), statistics.median(evals),
                     max(peaks), detail))
        print(f"{label}: {statistics.median(walls):.2f} s", flush=True)

    start = time.perf_counter()
    engine = loop_engine(args.engine, "fixed-g")  # the one-leaf timings run the fixed-g model
    probe = slab_from_depths([1.0], [1.0], LeafBiochemistry().g)
    (engine or AddingDoublingTable())(probe)  # the slab table: rendered or read from the cache, sampled once
    print(f"{args.engine} slab table (g {LeafBiochemistry().g:g}, once per process): "
          f"{time.perf_counter() - start:.2f} s, not in the timings below", flush=True)
    for step in (1.0, 5.0):
        wl, r, t = on_grid(leaf, step)
        timed(f"constrained fit, {wl.size} wavelengths ({step:g} nm)",
              lambda: fit_leaf(wl, r, t, BASE_EFFECTS, engine=engine))
    wl, r, t = on_grid(leaf, 5.0)
    timed(f"PROSPECT-D inversion, {wl.size} wavelengths (5 nm)", lambda: invert_prospect(wl, r, t, leaf.sample_id))
    timed("closed loop (baseline, loop, CV, anchor), 5 nm", lambda: analyse_leaf(leaf, LoopConfig(engine=args.engine, model="fixed-g"), engine=engine))
    print("\n| task | wall s (median) | min | max | model evaluations | peak RSS MiB | result |")
    print("|---|---|---|---|---|---|---|")
    for label, med, lo, hi, ev, peak, detail in rows:
        print(f"| {label} | {med:.2f} | {lo:.2f} | {hi:.2f} | {ev:.0f} | {peak:.0f} | {detail} |")


def describe(out) -> str:
    if hasattr(out, "loop"):
        return (f"added {', '.join(out.loop.added) or 'nothing'}; RMSE R {out.loop.final.rmse_r:.4f}, "
                f"T {out.loop.final.rmse_t:.4f}")
    if hasattr(out, "rmse_r"):
        return f"RMSE R {out.rmse_r:.4f}, T {out.rmse_t:.4f}"
    return ""


def leaf_set(args) -> None:
    """The loop command on the leaf set, in this process, under the memory sampler."""
    if not args.angers:
        raise SystemExit("--set needs --angers DIR")
    from harness.cli import main as cli

    total = len(list((Path(args.angers) / "spectra").glob("*.csvy")))
    leaves = args.leaves or total
    command = ["loop", "--angers", str(args.angers), "--leaves", str(leaves), "--jobs", str(args.jobs)]
    if args.results:
        command += ["--results", str(args.results), "--run-id", args.run_id]
    else:
        command += ["--results", tempfile.mkdtemp(prefix="povleaf-bench-"), "--run-id", "loop"]
    print(f"# closed loop, {min(leaves, total)} of {total} ANGERS leaves, {args.jobs} worker(s); "
          f"{platform.platform()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}", flush=True)
    print("# python -m harness " + " ".join(command), flush=True)
    with PeakMemory(interval_s=0.5) as memory:
        start = time.perf_counter()
        code = cli(command)
        wall = time.perf_counter() - start
    if code:
        raise SystemExit(code)
    print("\n| leaves | workers | wall s | wall s per leaf | peak RSS MiB (this process + workers) |")
    print("|---|---|---|---|---|")
    print(f"| {min(leaves, total)} | {args.jobs} | {wall:.0f} | {wall / min(leaves, total):.2f} | {memory.peak_mib:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--angers", default=None, help="ANGERS folder")
    parser.add_argument("--leaf", default=None, help="ANGERS id for the one-leaf figures (default: the first)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--engine", choices=("povray", "adding-doubling"), default="povray",
                        help="multiple-scattering slab engine of the one-leaf fits (g 0.5, the fixed-g model)")
    parser.add_argument("--set", action="store_true", help="the whole leaf set through the loop")
    parser.add_argument("--leaves", type=int, default=0, help="with --set: this many leaves (default: all)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="with --set: Dask worker processes")
    parser.add_argument("--results", type=Path, default=None, help="with --set: keep the report here "
                        "(default: a temporary folder)")
    parser.add_argument("--run-id", default="loop-angers", help="with --set and --results: the report's folder")
    args = parser.parse_args()
    if args.set:
        leaf_set(args)
    else:
        one_leaf(args)


if __name__ == "__main__":
    main()
