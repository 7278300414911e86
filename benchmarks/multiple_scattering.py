"""Multiple-scattering forward model: renders per (R, T) evaluation, wall time per 1,000.

Run: python benchmarks/multiple_scattering.py [--sets 48] [--repeats 1]
Leaf-like slabs (albedo 0.5-0.999, tau 0.5-10, three shared g values) through
``forward(params, scattering="multiple")`` with a fresh cache each repeat.  The
cost is linear in the number of tiles (up to three slabs each), so the time per
1,000 evaluations is the measured time scaled by 1000 / sets (printed as such).
``--table``: the reproduction's multiple-scattering table
(:func:`harness.render.order_table.build_tabulated_model`: 19 tau x 33 albedo x 10 g
nodes read from the orders of 190 conservative slabs; about 9 minutes on 2 cores from an
empty cache) from the render cache (default cache; it renders what is missing), and the
rate at which it evaluates 100,000 slabs by interpolation.  ``--albedo-table``: the same
for the earlier table of 630 slabs rendered albedo by albedo
(``TabulatedModel.build()``, about 20 minutes from an empty cache).
Not a timed test: it prints medians on whatever machine it runs on.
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
from harness.render.forward import forward  # noqa: E402
from harness.model.params import LeafParams  # noqa: E402
from harness.render.order_table import build_tabulated_model  # noqa: E402
from harness.render.tabulated import TabulatedModel, held_out_slabs  # noqa: E402


def leaf_like_sets(n: int, seed: int = 2) -> LeafParams:
    rng = np.random.default_rng(seed)
    tau = rng.uniform(0.5, 10.0, n)
    omega = rng.uniform(0.5, 0.999, n)
    g = rng.permutation(np.resize([0.0, 0.3, 0.6], n))
    return LeafParams(tau * (1 - omega), tau * omega, g)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=48)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--table", action="store_true", help="the table from rendered orders instead (see above)")
    parser.add_argument("--albedo-table", action="store_true", help="the table rendered albedo by albedo instead")
    args = parser.parse_args()
    if args.table or args.albedo_table:
        table_rate(build_tabulated_model if args.table else TabulatedModel.build)
        return
    params = leaf_like_sets(args.sets)
    times, renders, orders, peak = [], [], None, 0.0
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as cache_dir, PeakMemory() as memory:
            start = time.perf_counter()
            result = forward(params, scattering="multiple", cache=RenderCache(cache_dir))
            times.append(time.perf_counter() - start)
            renders.append(len(result.renders) + result.multiple_scattering.renders)
            orders = result.multiple_scattering.orders
        peak = max(peak, memory.peak_mib)
    wall = statistics.median(times)
    print(f"{platform.node()} ({os.cpu_count()} CPUs), {time.strftime('%Y-%m-%d')}")
    print(f"{args.sets} leaf-like slabs, median of {args.repeats}: {wall:.1f} s wall")
    print(f"renders: {renders[0]} in all = {renders[0] / args.sets:.3f} per (R, T) evaluation "
          f"(one render per order serves every slab of the batch)")
    print(f"orders per slab: median {np.median(orders):.0f}, max {orders.max()}")
    print(f"wall time per 1,000 evaluations: {wall * 1000 / args.sets:.0f} s (scaled from {args.sets})")
    print(f"peak RSS (this process and its POV-Ray children): {peak:.0f} MiB")


def table_rate(build, evaluations: int = 100_000) -> None:
    with PeakMemory() as memory:
        start = time.perf_counter()
        table = build()
        built = time.perf_counter() - start
        slabs = held_out_slabs(evaluations)
        start = time.perf_counter()
        table(slabs)
        rate = evaluations / (time.perf_counter() - start)
    print(f"{platform.node()} ({os.cpu_count()} CPUs), {time.strftime('%Y-%m-%d')}")
    print(f"table of {table.reflectance.size} nodes: {built:.1f} s to build with the render cache")
    print(f"{evaluations:,} evaluations by interpolation: {rate:,.0f} per second; peak RSS {memory.peak_mib:.0f} MiB")


if __name__ == "__main__":
    main()
