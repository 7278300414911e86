"""Per-wavelength inversion speed: wall time per leaf at 1 nm over 400-2450 nm, with real renders.

Run: python benchmarks/inversion_speed.py [--repeats 3] [--leaves 1] [--angers DIR --leaf ID]
        [--parameterisation hyperblend] [--jacobian broyden] [--scattering single] [--scipy] [--mapped]
        [--anchors]

Each repeat fits the leaf (or ``--leaves`` copies of the leaf set, batched
together) from an empty render cache: the grid of real renders that gives the
starting points, then the batched Levenberg-Marquardt (one forward call per
iteration for every wavelength).  Printed: medians over repeats of the wall time
per leaf, evaluations per wavelength (grid included, and the fit alone),
forward calls, renders per forward call, and the fit's RMSE and convergence.

``--mapped`` times, in the same repeats and alternating with it, the fit searched
on the closed-form single scattering and corrected by renders (``invert(...,
surrogate=closed_form_model)``, output space mapping: a few render calls of one
evaluation per wavelength), with its start grid on the closed form too; printed
beside the direct fit with the ratio of medians, and how far the two fits' (R, T)
distances to the targets differ.

``--anchors`` times, in the same run and on the same leaf, what the field would use
instead: PROSPECT-D inverted on the whole spectrum (prosail, the loop's anchor,
:func:`harness.fit.prospect_anchor.invert_prospect`), and iadpython's inverse
adding-doubling (IAD; Prahl et al. 1993) per wavelength with g held at 0.5 (two
measurements, two unknowns), one ``Experiment`` for every wavelength so that its
start grid is computed once, on every ``--iad-every``-th wavelength and scaled to the
leaf.  HyperBlend 0.1's published figure is about 11 s per wavelength (Blender).

``--scipy`` adds a count on the closed-form model (no renders): the same
targets fitted per wavelength by ``scipy.optimize.least_squares`` (dogbox,
ftol 1e-2, xtol 1e-5, diff_step 5e-3: HyperBlend's settings; same starts), against the batched optimiser.  scipy spends
``nfev + n * njev`` evaluations per wavelength; run in lockstep across
wavelengths (the best a per-wavelength driver could batch) it would need as
many forward calls as its slowest wavelength has rounds.

Not a timed test: numbers depend on the machine and its load; the target is
under 60 s per leaf on a 2-core machine.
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

from harness.render.cache import RenderCache  # noqa: E402
from harness.model.hyperblend import parameterisation as get_parameterisation  # noqa: E402
from harness.fit.inversion import CONVERGED, CountingModel, RenderedGrid, closed_form_model, invert, make_model  # noqa: E402


def load_leaf(args):
    if args.angers:
        from harness.io.spectra import read_angers

        leaf = read_angers(args.angers, [args.leaf])[0] if args.leaf else read_angers(args.angers)[0]
    else:
        from harness.io.prospect_targets import prospect_leaf

        leaf = prospect_leaf()
    sel = (leaf.wavelength_nm >= args.wl_min) & (leaf.wavelength_nm <= args.wl_max)
    sel &= np.isclose(np.mod(leaf.wavelength_nm - args.wl_min, args.step), 0) | np.isclose(
        np.mod(leaf.wavelength_nm - args.wl_min, args.step), args.step)
    return leaf.sample_id, leaf.wavelength_nm[sel], leaf.reflectance[sel], leaf.transmittance[sel]


def one_run(args, r, t, mapped: bool = False) -> dict:
    p = get_parameterisation(args.parameterisation)
    with tempfile.TemporaryDirectory(prefix="povleaf-bench-") as cache_dir, PeakMemory() as memory:
        with make_model(args.scattering, cache=RenderCache(cache_dir), workers=args.workers) as base:
            model = CountingModel(base)
            start = time.perf_counter()
            if mapped:
                grid, grid_s = None, float("nan")  # the surrogate's grid: inside the fit, no render
                options = {"surrogate": closed_form_model}
            else:
                grid = RenderedGrid.build(p, model=model)
                grid_s = time.perf_counter() - start
                options = {}
            fit = invert(np.tile(r, args.leaves), np.tile(t, args.leaves), p, model=model, start=grid,
                         jacobian=args.jacobian, max_iterations=args.max_iterations, tol=args.tol, **options)
            wall = time.perf_counter() - start
    valid = fit.status != "skipped"
    problems = int(valid.sum())
    return {
        "wall_s_per_leaf": wall / args.leaves,
        "grid_s": grid_s,
        "evaluations_per_wavelength": model.evaluations / problems,
        "fit_evaluations_per_wavelength": float(fit.evaluations[valid].mean()),
        "forward_calls": model.calls,
        "renders_per_call": model.render_count / model.calls,
        "renders_run": model.rendered,
        "largest_batch": max(model.batch_sizes),
        "converged": float((fit.status[valid] == CONVERGED).mean()),
        "rmse_r": fit.rmse()[0],
        "rmse_t": fit.rmse()[1],
        "forward_wall_share": model.wall_s / wall,
        "peak_rss_mib": memory.peak_mib,
        "distance": fit.distance,
    }


def scipy_comparison(args, r, t) -> None:
    """Evaluation counts of scipy per wavelength against the batched optimiser, on the closed form."""
    from scipy.optimize import least_squares

    p = get_parameterisation(args.parameterisation)
    grid = RenderedGrid.build(p, model=closed_form_model)
    x0 = grid(r, t)
    lo, hi = p.search_lower, p.search_upper
    span = hi - lo
    start = time.perf_counter()
    batched = invert(r, t, p, model=closed_form_model, start=grid, jacobian=args.jacobian,
                     max_iterations=args.max_iterations, tol=args.tol)
    batched_s = time.perf_counter() - start
    evals, rounds, err, dist = [], [], [], []
    start = time.perf_counter()
    for k in range(r.size):
        def residual(u, k=k):
            out = closed_form_model(p.to_leaf(lo + span * u))
            return [out.reflectance[0] - r[k], out.transmittance[0] - t[k]]

        u0 = np.clip((x0[k] - lo) / span, 0, 1)
        # HyperBlend's own settings (its optimize_single_wl): dogbox, ftol 1e-2, xtol 1e-5, diff_step 5e-3
        res = least_squares(residual, u0, bounds=(0, 1), method="dogbox", diff_step=5e-3, ftol=1e-2, xtol=1e-5,
                            gtol=None)
        evals.append(res.nfev + p.size * res.njev)
        rounds.append(res.nfev + res.njev)
        err.append(np.abs(res.fun).max())
        dist.append(np.hypot(*res.fun))
    scipy_s = time.perf_counter() - start
    err, evals, rounds, dist = np.array(err), np.array(evals), np.array(rounds), np.array(dist)
    e_b = np.maximum(np.abs(batched.error_r), np.abs(batched.error_t))
    reach = e_b <= args.tol  # targets the batched fit reached
    print("\nclosed-form model, no renders (evaluation counts):\n")
    print("| optimiser | targets | evaluations / wavelength | forward calls (lockstep rounds) | within tol | "
          "mean (R, T) distance | CPU s |")
    print("|---|---|---|---|---|---|---|")
    print(f"| batched LM ({args.jacobian}) | all {r.size} | {batched.evaluations.mean():.1f} | {batched.forward_calls} | "
          f"{(e_b <= args.tol).mean():.1%} | {batched.distance.mean():.4f} | {batched_s:.2f} |")
    print(f"| scipy least_squares per wavelength (HyperBlend settings) | all {r.size} | {evals.mean():.1f} | {rounds.max()} | "
          f"{(err <= args.tol).mean():.1%} | {dist.mean():.4f} | {scipy_s:.2f} |")
    if reach.any():
        print(f"| batched LM ({args.jacobian}) | reached {reach.sum()} | {batched.evaluations[reach].mean():.1f} | "
              f"{batched.iterations[reach].max()} | 100% | {batched.distance[reach].mean():.2g} | |")
        print(f"| scipy least_squares per wavelength (HyperBlend settings) | reached {reach.sum()} | {evals[reach].mean():.1f} | "
              f"{rounds[reach].max()} | {(err[reach] <= args.tol).mean():.1%} | {dist[reach].mean():.2g} | |")


def anchors(args, wl, r, t) -> None:
    """Wall time of a PROSPECT-D inversion and of IAD on the same leaf, this run."""
    import iadpython

    from harness.fit.prospect_anchor import invert_prospect

    start = time.perf_counter()
    fit = invert_prospect(wl, r, t)
    prospect_s = time.perf_counter() - start
    pick = np.arange(0, wl.size, args.iad_every)
    sample = iadpython.Sample(a=0.5, b=1.0, g=0.5, n=1.0, n_above=1.0, n_below=1.0, quad_pts=8)
    experiment = iadpython.Experiment(r=float(r[0]), t=float(t[0]), sample=sample, default_g=0.5)
    start = time.perf_counter()
    experiment.invert_scalar_rt()  # the first inversion computes the start grid of g 0.5
    grid_s = time.perf_counter() - start
    start = time.perf_counter()
    for k in pick:
        experiment.m_r, experiment.m_t = float(r[k]), float(t[k])
        experiment.invert_scalar_rt()
    iad_s = (time.perf_counter() - start) / pick.size
    print("\nanchors on the same leaf, this run:\n")
    print("| method | wall s per leaf | s per wavelength |")
    print("|---|---|---|")
    print(f"| PROSPECT-D whole-spectrum inversion (prosail; {len(fit.values)} parameters, {fit.evaluations} runs, "
          f"{wl.size} wavelengths) | {prospect_s:.2f} | |")
    print(f"| iadpython inverse adding-doubling, g 0.5, 8 quadrature points, index-matched faces (grid "
          f"{grid_s:.2f} s once, then {pick.size} wavelengths timed) | {grid_s + iad_s * wl.size:.0f} "
          f"(grid + {wl.size} x per wavelength) | {iad_s:.3f} |")
    print(f"\npublished, not run: HyperBlend 0.1 (Blender, 4-core CPU) about 11 s per wavelength, "
          f"{11.0 * wl.size:.0f} s for {wl.size} wavelengths")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed runs with renders (0: none, e.g. with --scipy)")
    parser.add_argument("--leaves", type=int, default=1, help="copies of the leaf fitted in one batch")
    parser.add_argument("--angers", default=None, help="ANGERS folder (default: the embedded PROSPECT-D leaf)")
    parser.add_argument("--leaf", default=None, help="ANGERS id (default: the first)")
    parser.add_argument("--wl-min", type=float, default=400.0)
    parser.add_argument("--wl-max", type=float, default=2450.0)
    parser.add_argument("--step", type=float, default=1.0)
    parser.add_argument("--parameterisation", default="hyperblend")
    parser.add_argument("--jacobian", default="broyden", choices=("broyden", "fd"))
    parser.add_argument("--scattering", default="single")
    parser.add_argument("--max-iterations", type=int, default=30)
    parser.add_argument("--tol", type=float, default=2.5e-4)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--scipy", action="store_true", help="also count scipy per wavelength on the closed form")
    parser.add_argument("--mapped", action="store_true",
                        help="also time the fit searched on the closed form and corrected by renders")
    parser.add_argument("--anchors", action="store_true",
                        help="also time PROSPECT-D's inversion and iadpython's IAD on the same leaf")
    parser.add_argument("--iad-every", type=int, default=20, help="IAD on every k-th wavelength (scaled to the leaf)")
    args = parser.parse_args()
    if args.mapped and args.scattering != "single":
        parser.error("--mapped corrects the closed-form single scattering: it needs --scattering single")

    leaf, wl, r, t = load_leaf(args)
    print(f"# inversion speed: {leaf}, {wl.size} wavelengths {wl[0]:g}-{wl[-1]:g} nm, {args.parameterisation}, "
          f"{args.scattering} scattering, {args.jacobian} Jacobian, {args.leaves} leaf/leaves per batch")
    print(f"# {platform.platform()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; medians of {args.repeats}, "
          "each from an empty render cache\n")
    methods = ("direct", "mapped") if args.mapped else ("direct",)
    runs = {method: [] for method in methods}
    for k in range(args.repeats):
        # alternate the order, so that neither method always runs first on a warm machine
        for method in (methods if k % 2 == 0 else methods[::-1]):
            runs[method].append(one_run(args, r, t, mapped=method == "mapped"))
            print(f"repeat {k + 1}, {method}: {runs[method][-1]['wall_s_per_leaf']:.1f} s per leaf, "
                  f"{runs[method][-1]['forward_calls']} forward calls, load {os.getloadavg()[0]:.2f}", flush=True)
    for method in methods:
        if runs[method]:
            print(f"\n{method} fit:\n")
            print("| quantity | median | min | max |")
            print("|---|---|---|---|")
            for key in runs[method][0]:
                if key == "distance":
                    continue
                values = [run[key] for run in runs[method]]
                print(f"| {key} | {statistics.median(values):.4g} | {min(values):.4g} | {max(values):.4g} |")
    if args.mapped and args.repeats:
        ratio = (statistics.median(run["wall_s_per_leaf"] for run in runs["direct"])
                 / statistics.median(run["wall_s_per_leaf"] for run in runs["mapped"]))
        gap = runs["mapped"][0]["distance"] - runs["direct"][0]["distance"]
        gap = gap[np.isfinite(gap)]
        print(f"\nmapped vs direct: x{ratio:.2f} faster (ratio of medians); (R, T) distance to the target, mapped "
              f"minus direct: median {np.median(gap):.2g}, 99th percentile {np.percentile(gap, 99):.2g}, largest "
              f"{gap.max():.2g}, smallest {gap.min():.2g}; mean distance {np.nanmean(runs['mapped'][0]['distance']):.6f} "
              f"vs {np.nanmean(runs['direct'][0]['distance']):.6f}")
    if args.scipy:
        scipy_comparison(args, r, t)
    if args.anchors:
        anchors(args, wl, r, t)


if __name__ == "__main__":
    main()
