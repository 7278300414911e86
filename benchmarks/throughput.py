"""Forward-model throughput: (R, T) evaluations per wall second, and POV-Ray's fixed cost.

Run: python benchmarks/throughput.py [--sets 10000] [--repeats 3]
Not a timed test: it prints medians over repeats, on whatever machine it runs on.
Every render goes to a fresh temporary cache, so nothing is served from cache.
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

from harness.render import povray  # noqa: E402
from harness.render.cache import RenderCache  # noqa: E402
from harness.render.forward import forward  # noqa: E402
from harness.model.params import LeafParams  # noqa: E402


def random_sets(n: int, distinct_g: int, seed: int = 1) -> LeafParams:
    """n slabs, tau log-uniform in 0.05-10, albedo uniform, g drawn from ``distinct_g`` values."""
    rng = np.random.default_rng(seed)
    tau = 10 ** rng.uniform(np.log10(0.05), 1.0, n)
    omega = rng.uniform(0.0, 1.0, n)
    g = rng.permutation(np.resize(np.linspace(-0.9, 0.9, distinct_g), n))
    return LeafParams(tau * (1 - omega), tau * omega, g)


def timed_forward(params: LeafParams, repeats: int) -> tuple[float, float]:
    """(median wall s, peak RSS MiB of this process and its POV-Ray children) over ``repeats``."""
    times, peak = [], 0.0
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache_dir, PeakMemory() as memory:
            start = time.perf_counter()
            forward(params, cache=RenderCache(cache_dir))
            times.append(time.perf_counter() - start)
        peak = max(peak, memory.peak_mib)
    return statistics.median(times), peak


def process_overhead(repeats: int) -> float:
    """Median wall time of POV-Ray rendering a 1x1 empty scene."""
    times = []
    with tempfile.TemporaryDirectory() as workdir:
        scene = Path(workdir) / "empty.pov"
        scene.write_text("#version 3.7;\nbackground { rgb 0 }\ncamera { location -z look_at 0 }\n")
        job = povray.RenderJob(scene=scene, workdir=Path(workdir), width=1, height=1, library_paths=())
        for _ in range(repeats):
            start = time.perf_counter()
            povray.render(job)
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs; "
          f"POV-Ray {povray.povray_version()}; {time.strftime('%Y-%m-%d')}")
    overhead = process_overhead(args.repeats)
    print(f"POV-Ray process overhead (1x1 empty scene): {overhead:.3f} s median of {args.repeats}")
    cases = [
        ("one shared g (3 sets per tile)", 1),
        ("5 distinct g values", 5),
        ("every g distinct (1 set per tile)", args.sets),
    ]
    for label, distinct in cases:
        wall, peak = timed_forward(random_sets(args.sets, distinct), args.repeats)
        print(f"{args.sets} sets, {label}: {wall:.2f} s median of {args.repeats}, "
              f"{args.sets / wall:,.0f} evaluations per second, peak RSS {peak:.0f} MiB")


if __name__ == "__main__":
    main()
