"""Scaling: forward() throughput on a local Dask cluster of 1 and 2 workers, with peak memory.

Run:  python benchmarks/scaling.py [--sets 10000] [--repeats 5]
      python benchmarks/scaling.py --sweep 250,500,1000,2000 --threads 1,2,3 [--repeats 3]

The first form times ``forward`` (single scattering, every render from an empty
cache) on a LocalCluster of 1 worker and one of 2 workers, both up at once and
run in turn within each repeat so that the 2-vs-1 ratio comes from one run of
the same machine; the in-process thread pool is a third row for reference.
Peak memory is the largest sum of resident set sizes of this process, the
backend's worker processes and their POV-Ray children, sampled every 20 ms.

The second form measures throughput against tiles per render
(``harness.render.forward.TILES_PER_RENDER``) and threads per worker on 2-worker
LocalClusters, and the earlier chunking (one render per CPU, in
process), all configurations in turn within each repeat.
Not a timed test: medians over repeats, on whatever machine it runs on.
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

import distributed

sys.path.insert(0, str(Path(__file__).resolve().parent))
from peak_memory import PeakMemory  # noqa: E402
from throughput import random_sets  # noqa: E402

import harness.render.forward as fwd  # noqa: E402
from harness.render import povray  # noqa: E402
from harness.render.backend import RENDERS_PER_WORKER, Backend, InProcessBackend, local_cluster  # noqa: E402
from harness.render.cache import RenderCache  # noqa: E402
from harness.scene.batch import pack_tiles  # noqa: E402

CASES = (("one shared g (3 sets per tile)", 1), ("every g distinct (1 set per tile)", None))


def worker_pids(backend: Backend) -> list[int]:
    """Process ids of a Dask backend's workers ([] in process)."""
    client = getattr(backend, "client", None)
    return sorted(client.run(os.getpid).values()) if client is not None else []


def timed_run(params, backend: Backend, roots, exclude) -> tuple[float, int]:
    """Wall seconds and peak memory of one forward() from an empty cache."""
    with tempfile.TemporaryDirectory() as cache_dir, PeakMemory(roots, exclude) as memory:
        start = time.perf_counter()
        fwd.forward(params, cache=RenderCache(cache_dir), backend=backend)
        wall = time.perf_counter() - start
    return wall, memory.peak


def case_params(sets: int, distinct: int | None):
    return random_sets(sets, distinct or sets)


def header() -> str:
    return (f"{time.strftime('%Y-%m-%d')}, {platform.node()} {platform.machine()}, nproc {os.cpu_count()}, "
            f"POV-Ray {povray.povray_version()}, distributed {distributed.__version__}, "
            f"TILES_PER_RENDER {fwd.TILES_PER_RENDER}, {RENDERS_PER_WORKER} threads per worker")


def scaling(sets: int, repeats: int) -> None:
    """The 1-vs-2-worker table."""
    print(header())
    start = time.perf_counter()
    one = local_cluster(1)
    started = {"1 worker": time.perf_counter() - start}
    start = time.perf_counter()
    two = local_cluster(2)
    started["2 workers"] = time.perf_counter() - start
    backends = {"in process": InProcessBackend(RENDERS_PER_WORKER * (os.cpu_count() or 1)), "1 worker": one,
                "2 workers": two}
    pids = {name: worker_pids(b) for name, b in backends.items()}
    all_workers = [pid for name in ("1 worker", "2 workers") for pid in pids[name]]
    try:
        rows = []
        for label, distinct in CASES:
            params = case_params(sets, distinct)
            renders = len(fwd._chunks(pack_tiles(params).tile_count))
            walls = {name: [] for name in backends}
            peaks = {name: 0 for name in backends}
            for _ in range(repeats):
                for name, backend in backends.items():
                    roots = pids[name] or None
                    wall, peak = timed_run(params, backend, roots, all_workers)
                    walls[name].append(wall)
                    peaks[name] = max(peaks[name], peak)
            medians = {name: statistics.median(w) for name, w in walls.items()}
            for name in backends:
                rows.append((label, renders, name, started.get(name), medians[name], sets / medians[name],
                             medians["1 worker"] / medians[name], peaks[name]))
    finally:
        two.close()
        one.close()
    print(f"\n{sets} sets, medians of {repeats}, each from an empty cache\n")
    print("| case | renders | backend | start s | wall s | evaluations / s | speed-up vs 1 worker | peak RSS MiB |")
    print("|---|---|---|---|---|---|---|---|")
    for label, renders, name, start_s, wall, rate, ratio, peak in rows:
        start_text = f"{start_s:.2f}" if start_s is not None else "-"
        print(f"| {label} | {renders} | {name} | {start_text} | {wall:.2f} | {rate:,.0f} | {ratio:.2f} | "
              f"{peak / 2**20:,.0f} |")


def sweep(sets: int, repeats: int, sizes: list[int], threads: list[int]) -> None:
    """Throughput against tiles per render and threads per worker (2 workers), interleaved.

    All clusters are up at once and every configuration runs once per repeat, in
    turn, so that load from other users of the machine falls on all of them alike.
    """
    print(header())
    cpus = os.cpu_count() or 1
    clusters = {t: local_cluster(2, threads=t) for t in threads}
    try:
        for label, distinct in CASES:
            params = case_params(sets, distinct)
            tiles = pack_tiles(params).tile_count
            configs = [("before: 1 render per CPU, in process", InProcessBackend(cpus), -(-tiles // cpus))]
            configs += [(f"2 workers x {t} threads", clusters[t], size) for t in threads for size in sizes]
            walls = {k: [] for k in range(len(configs))}
            for _ in range(repeats):
                for k, (_, backend, size) in enumerate(configs):
                    walls[k].append(_timed_with_tiles(params, backend, size))
            print(f"\n{label}: {sets} sets, {tiles} tiles, medians of {repeats} (interleaved)\n")
            print("| backend | tiles per render | renders | wall s | evaluations / s |")
            print("|---|---|---|---|---|")
            for k, (name, _, size) in enumerate(configs):
                wall = statistics.median(walls[k])
                renders = len(fwd._chunks(tiles, size))
                print(f"| {name} | {size} | {renders} | {wall:.2f} | {sets / wall:,.0f} |", flush=True)
    finally:
        for cluster in clusters.values():
            cluster.close()


def _timed_with_tiles(params, backend: Backend, size: int) -> float:
    """Wall seconds of one forward() with TILES_PER_RENDER set to ``size``."""
    saved = fwd.TILES_PER_RENDER
    fwd.TILES_PER_RENDER = size
    try:
        return timed_run(params, backend, None, [])[0]
    finally:
        fwd.TILES_PER_RENDER = saved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sweep", help="comma-separated tiles per render to compare (second form)")
    parser.add_argument("--threads", default=str(RENDERS_PER_WORKER), help="comma-separated threads per worker")
    args = parser.parse_args()
    if args.sweep:
        sweep(args.sets, args.repeats, [int(v) for v in args.sweep.split(",")],
              [int(v) for v in args.threads.split(",")])
    else:
        scaling(args.sets, args.repeats)


if __name__ == "__main__":
    main()
