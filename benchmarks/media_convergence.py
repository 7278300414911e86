"""Media discretisation error against cost: how the default MediaQuality was chosen.

Run: python benchmarks/media_convergence.py
Renders the 200-slab validation grid (tau 0.05-10) plus thick slabs (tau 15 and 20,
the largest accepted)
with several POV-Ray sampling settings and prints, for each, the worst relative
error of R and T against the closed form (T only where T > 1e-4, below which
half-float output and tolerance are absolute) and the median wall time.
"""

from __future__ import annotations

import statistics
import tempfile
import time

import numpy as np

from harness.render.cache import RenderCache
from harness.render.forward import forward
from harness.scene.batch import MediaQuality
from harness.physics.single_scattering import slab_single_scattering
from harness.validate.validation import validation_grid

SETTINGS = [
    MediaQuality(method=1, intervals=100, samples=1),
    MediaQuality(method=3, intervals=10, samples=3),
    MediaQuality(method=2, intervals=25, samples=3),
    MediaQuality(method=2, intervals=50, samples=3),
    MediaQuality(method=2, intervals=100, samples=1),
    MediaQuality(method=2, intervals=100, samples=3),
    MediaQuality(method=2, intervals=100, samples=5),
]


def worst_relative(rendered, exact, floor):
    keep = exact > floor
    return float(np.max(np.abs(rendered[keep] / exact[keep] - 1.0))) if keep.any() else float("nan")


def main() -> None:
    grids = {
        "tau<=10": validation_grid(),
        "tau 15-20": validation_grid(optical_thickness=(15.0, 20.0)),
    }
    print("nan: no value above 1e-4 in that grid")
    print(f"{'setting':48s} {'grid':10s} {'max|dR/R|':>10s} {'max|dT/T|':>10s} {'wall s':>7s}")
    for quality in SETTINGS:
        for name, params in grids.items():
            exact = slab_single_scattering(params)
            times = []
            for _ in range(3):
                with tempfile.TemporaryDirectory() as cache_dir:
                    start = time.perf_counter()
                    rendered = forward(params, quality, cache=RenderCache(cache_dir))
                    times.append(time.perf_counter() - start)
            label = f"method {quality.method}, {quality.intervals} intervals x {quality.samples} samples"
            print(
                f"{label:48s} {name:10s} "
                f"{worst_relative(rendered.reflectance, exact.reflectance, 1e-4):10.2e} "
                f"{worst_relative(rendered.transmittance, exact.transmittance, 1e-4):10.2e} "
                f"{statistics.median(times):7.2f}"
            )


if __name__ == "__main__":
    main()
