"""Blender Cycles renderer: wall time per parameter set, lateral leakage, spp bias.

Run: python benchmarks/cycles_timing.py [--samples 4096 16384 65536] [--repeats 3]
                                        [--leakage] [--spp-bias]
Not a timed test: it prints medians over repeats on whatever machine it runs on.

* Timing: six slabs (tau 0.1-10, albedo 0.5-0.99, g 0-0.9), single scattering
  (volume_bounces 0) and multiple (1024), for each sample count; the whole
  ``render_cycles`` call (factory reset, scene, whites, two renders a slab) over
  the number of slabs, and the fixed cost of a call with one empty slab.
* ``--leakage``: R and T at lateral ratios 10, 30, 100, 300 and 1000 with one
  seed (the same paths until one reaches an edge), multiple scattering at albedo
  0.99 and g 0.5 and 0.9.
* ``--spp-bias``: the mean over seeds of single-scattering R and T rendered with
  several Cycles samples per pixel (not what harness.render.cycles does), against the
  closed form: the reason harness.render.cycles renders one sample per pixel.
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import tempfile
from pathlib import Path

import numpy as np

from harness.render import cycles
from harness.model.params import LeafParams
from harness.physics.single_scattering import slab_single_scattering


def slabs(rows) -> LeafParams:
    albedo, tau, g = (np.array(c, dtype=float) for c in zip(*rows))
    return LeafParams(tau * (1 - albedo), tau * albedo, g)


TIMING_SETS = slabs([(0.5, 0.1, 0.0), (0.9, 0.5, 0.5), (0.99, 1.0, 0.0),
                     (0.75, 2.0, 0.9), (0.95, 5.0, 0.5), (0.99, 10.0, 0.5)])


def timing(sample_counts, repeats: int) -> None:
    print("| paths per value | bounces | s per set (call / 6) | fixed s per call |")
    print("|---|---|---|---|")
    for samples in sample_counts:
        for bounces in (cycles.SINGLE_SCATTERING, cycles.MULTIPLE_SCATTERING):
            per_set, fixed = [], []
            for r in range(repeats):
                res = cycles.render_cycles(TIMING_SETS, samples=samples, seed=r,
                                           volume_bounces=bounces)
                per_set.append(res.wall_s / len(TIMING_SETS))
                empty = cycles.render_cycles(LeafParams(0.0, 0.0), samples=samples, seed=r,
                                             volume_bounces=bounces)
                fixed.append(empty.wall_s)
            print(f"| {res.samples} | {bounces} | {statistics.median(per_set):.3f} "
                  f"| {statistics.median(fixed):.3f} |", flush=True)


def leakage(samples: int) -> None:
    params = slabs([(0.99, 0.1, 0.5), (0.99, 2.0, 0.5), (0.99, 10.0, 0.5), (0.99, 1.0, 0.9)])
    ratios = (10.0, 30.0, 100.0, 300.0, 1000.0)
    runs = {r: cycles.render_cycles(params, samples=samples, seed=3, width_ratio=r) for r in ratios}
    ref = runs[1000.0]
    print("| albedo, tau, g | ratio | R | T | (R - R_1000)/SE | (T - T_1000)/SE |")
    print("|---|---|---|---|---|---|")
    for i in range(len(params)):
        label = (f"0.99, {params.optical_thickness[i]:g}, {params.g[i]:g}")
        for r in ratios:
            res = runs[r]
            dr = (res.reflectance[i] - ref.reflectance[i]) / ref.reflectance_se[i]
            dt = (res.transmittance[i] - ref.transmittance[i]) / ref.transmittance_se[i]
            print(f"| {label} | {r:g} | {res.reflectance[i]:.6f} | {res.transmittance[i]:.6f} "
                  f"| {dr:+.3f} | {dt:+.3f} |", flush=True)


def spp_bias(pixels_side: int, seeds: int) -> None:
    """Single scattering at several samples per pixel, through the module's scene."""
    import bpy

    params = slabs([(0.75, 2.0, 0.0)])
    exact = slab_single_scattering(params)
    print("| spp | R mean over seeds | bias / exact | z | T mean | bias / exact | z |")
    print("|---|---|---|---|---|---|---|")
    for spp in (1, 4, 16, 64, 256):
        got = {"R": [], "T": []}
        for seed in range(seeds):
            scene = cycles._configure_scene(bpy, side=pixels_side, seed=seed,
                                            volume_bounces=cycles.SINGLE_SCATTERING, threads=2)
            scene.cycles.samples = spp
            objects = cycles._build_objects(bpy, scene)
            with tempfile.TemporaryDirectory() as work:
                renderer = cycles._Renderer(bpy, scene, Path(work))
                cycles._show_only(objects, objects.leaf)
                cycles._set_leaf(objects, params.sigma_a[0], params.sigma_s[0], params.g[0])
                cycles._place(objects, thickness=1.0, width_ratio=cycles.WIDTH_RATIO)
                got["R"].append(renderer.render(objects.top, "r").mean() / cycles.IDEAL_WHITE)
                got["T"].append(renderer.render(objects.bottom, "t").mean() / cycles.IDEAL_WHITE)
        cells = []
        for key, want in (("R", exact.reflectance[0]), ("T", exact.transmittance[0])):
            values = np.array(got[key])
            se = values.std(ddof=1) / math.sqrt(seeds)
            cells += [f"{values.mean():.6f}", f"{values.mean() / want - 1:+.2e}",
                      f"{(values.mean() - want) / se:+.1f}"]
        print(f"| {spp} | " + " | ".join(cells) + " |", flush=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, nargs="+", default=[4096, 16384, 65536])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--leakage", action="store_true")
    parser.add_argument("--spp-bias", action="store_true")
    args = parser.parse_args(argv)
    ok, version = cycles.bpy_available()
    if not ok:
        raise SystemExit(version)
    print(f"Blender {version}, {platform.machine()}, {platform.python_version()}")
    timing(args.samples, args.repeats)
    if args.leakage:
        leakage(65536)
    if args.spp_bias:
        spp_bias(64, 8)


if __name__ == "__main__":
    main()
