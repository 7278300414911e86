"""Render server against one-shot POV-Ray runs: per-render time, idle cost, throughput, inversion.

Run: python benchmarks/render_server.py [--renders 15] [--sets 10000] [--repeats 3]
        [--angers DIR --leaf ID] [--inversion-repeats 1] [--skip-inversion]

Printed, each case one-shot and served in the same run (alternating, so that the
load of a shared machine falls on both alike):

* the median wall time of one small render (10 sets, a 12-pixel row) one-shot
  (``harness.render.povray.render_one_shot``) and through a
  :class:`harness.render.server.ServerPool`, back to back, with one process and
  with the pool's spare processes, and the ratios;
* the CPU an idle server uses (``/proc/<pid>/stat`` utime + stime over 2 s, all
  its processes) and their resident memory;
* forward single-scattering throughput on ``--sets`` sets of one shared g
  (``benchmarks/throughput.py``'s sets, ``forward`` without a backend): one-shot,
  served by new processes, and served by the processes of the previous call (the
  default); POV-Ray start-up's share is the one-shot time less the served time,
  over the one-shot time;
* one ANGERS leaf's per-wavelength inversion, 400-2450 nm at 1 nm, real renders
  (``benchmarks/inversion_speed.py``'s run), with ``$POVLEAF_RENDER_SERVER`` off
  and on, and the CPU seconds of this process and of its POV-Ray children.

Not a timed test: numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from throughput import random_sets  # noqa: E402

from harness.model.params import LeafParams  # noqa: E402
from harness.render import povray, server  # noqa: E402
from harness.render.cache import RenderCache  # noqa: E402
from harness.render.forward import forward  # noqa: E402
from harness.scene.batch import BATCH_SCENE, SCENE_DIR, MediaQuality, batch_include, image_size, pack_tiles  # noqa: E402


def small_job(folder: Path) -> povray.RenderJob:
    """A batch render of 10 sets: 4 tiles and the whites, a 12-pixel row (served MIN_ROW_WIDTH wide)."""
    rng = np.random.default_rng(5)
    tiles = pack_tiles(LeafParams(rng.uniform(0.1, 3, 10), rng.uniform(0.1, 5, 10), 0.0))
    (folder / "batch.inc").write_text(batch_include(tiles, MediaQuality()))
    width, height = image_size(tiles)
    return povray.RenderJob(SCENE_DIR / BATCH_SCENE, folder, width, height, (SCENE_DIR,), mesh_row=True)


def per_render(renders: int) -> None:
    with tempfile.TemporaryDirectory() as folder, server.ServerPool(per_key=1) as single, \
            server.ServerPool() as spares:
        job = small_job(Path(folder))
        reference = povray.render_one_shot(job)
        for pool in (single, spares):
            assert np.array_equal(pool.render(job), reference)  # started, and the same pixels
        times = {"one-shot": [], "server, 1 process": [], "server, with spares": []}
        for _ in range(3):  # rounds: the modes take turns, each a block of renders back to back
            for label, run in (("one-shot", povray.render_one_shot), ("server, 1 process", single.render),
                               ("server, with spares", spares.render)):
                for _ in range(renders):
                    start = time.perf_counter()
                    run(job)
                    times[label].append(time.perf_counter() - start)
        base = statistics.median(times["one-shot"])
        print(f"\nper render, {job.width}-pixel batch row, median of 3 rounds x {renders} renders back to back:\n")
        print("| mode | median s | min s | max s | one-shot / this |")
        print("|---|---|---|---|---|")
        for label, values in times.items():
            median = statistics.median(values)
            print(f"| {label} | {median:.3f} | {min(values):.3f} | {max(values):.3f} | {base / median:.1f} |")
        print(f"\nprocesses in the pool with spares: {len(spares.servers)}")
        idle_cost(spares)


def _ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def idle_cost(pool: server.ServerPool, seconds: float = 2.0) -> None:
    time.sleep(0.5)  # every process back at its gate
    pids = [s.pid for s in pool.servers if s.pid]
    before, start = sum(_ticks(p) for p in pids), time.monotonic()
    time.sleep(seconds)
    used = (sum(_ticks(p) for p in pids) - before) / os.sysconf("SC_CLK_TCK")
    wall = time.monotonic() - start
    print(f"idle: {len(pids)} process(es) used {used:.2f} CPU s in {wall:.1f} s "
          f"({100 * used / wall / max(len(pids), 1):.2f}% of a core each); "
          f"resident {sum(_rss_mib(p) for p in pids):.0f} MiB in all")


@contextmanager
def server_env(value: str):
    old = os.environ.get(server.SERVER_ENV)
    os.environ[server.SERVER_ENV] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(server.SERVER_ENV)
        else:
            os.environ[server.SERVER_ENV] = old


def throughput(sets: int, repeats: int) -> None:
    params = random_sets(sets, 1)
    times = {"one-shot": [], "server, first call (processes start)": [], "server": []}
    server.default_pool().close()  # no process left from the per-render part
    for _ in range(repeats):
        for label in times:
            if "first" in label:
                server.default_pool().close()
            with tempfile.TemporaryDirectory() as cache_dir, server_env("off" if label == "one-shot" else "on"):
                start = time.perf_counter()
                forward(params, cache=RenderCache(cache_dir))
                times[label].append(time.perf_counter() - start)
    print(f"\nforward throughput, {sets} sets of one shared g, single scattering, median of {repeats}:\n")
    print("| mode | wall s | evaluations/s |")
    print("|---|---|---|")
    for label, values in times.items():
        median = statistics.median(values)
        print(f"| {label} | {median:.3f} | {sets / median:,.0f} |")
    one_shot, kept_s = statistics.median(times["one-shot"]), statistics.median(times["server"])
    print(f"\nPOV-Ray start-up share of the one-shot time: {(one_shot - kept_s) / one_shot:.0%}")


def inversion(args) -> None:
    import inversion_speed

    leaf_args = argparse.Namespace(angers=args.angers, leaf=args.leaf, wl_min=400.0, wl_max=2450.0, step=1.0,
                                   parameterisation="hyperblend", scattering="single", jacobian="broyden",
                                   max_iterations=30, tol=2.5e-4, workers=None, leaves=1)
    leaf, wl, r, t = inversion_speed.load_leaf(leaf_args)
    print(f"\nper-wavelength inversion, {leaf}, {wl.size} wavelengths, real renders, "
          f"{args.inversion_repeats} repeat(s) each, alternating:\n")
    print("| mode | wall s per leaf | forward calls | renders | CPU s (this process / POV-Ray) | "
          "converged | RMSE R, T | load |")
    print("|---|---|---|---|---|---|---|---|")
    for _ in range(args.inversion_repeats):
        for mode in ("off", "on"):
            with server_env(mode):
                own0 = resource.getrusage(resource.RUSAGE_SELF)
                kids0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                run = inversion_speed.one_run(leaf_args, r, t)
                server.default_pool().close()  # its processes reaped, so that their CPU time counts
                own1 = resource.getrusage(resource.RUSAGE_SELF)
                kids1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            own = own1.ru_utime + own1.ru_stime - own0.ru_utime - own0.ru_stime
            kids = kids1.ru_utime + kids1.ru_stime - kids0.ru_utime - kids0.ru_stime
            label = "server" if mode == "on" else "one-shot"
            print(f"| {label} | {run['wall_s_per_leaf']:.1f} | {run['forward_calls']} | {run['renders_run']} | "
                  f"{own:.1f} / {kids:.1f} | {run['converged']:.3f} | {run['rmse_r']:.4f}, {run['rmse_t']:.4f} | "
                  f"{os.getloadavg()[0]:.1f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--renders", type=int, default=15)
    parser.add_argument("--sets", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--angers", default=None, help="ANGERS folder (default: the embedded PROSPECT-D leaf)")
    parser.add_argument("--leaf", default=None)
    parser.add_argument("--inversion-repeats", type=int, default=1)
    parser.add_argument("--skip-inversion", action="store_true")
    args = parser.parse_args()
    print(f"# render server: {platform.platform()}, {os.cpu_count()} CPUs, POV-Ray {povray.povray_version()}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load {os.getloadavg()[0]:.2f}, "
          f"sandbox {povray.sandbox_status()['mechanism']}")
    per_render(args.renders)
    throughput(args.sets, args.repeats)
    if not args.skip_inversion:
        inversion(args)


if __name__ == "__main__":
    main()
