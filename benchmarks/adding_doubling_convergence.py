"""Quadrature convergence of the adding-doubling oracle: how DEFAULT_QUAD_PTS was chosen.

Run: python benchmarks/adding_doubling_convergence.py
150 slabs, g in {-0.9, -0.5, 0, 0.5, 0.9, 0.99} x tau in {0.01, 0.1, 1, 5, 20} x
omega in {0.1, 0.5, 0.9, 0.99, 1}.  Printed, per g and doubling of the Radau
points (8 -> 16 -> 32 -> 64): the largest absolute change over the 25 slabs of
that g of the hemispherical R and diffuse T
(:func:`harness.physics.adding_doubling.slab_adding_doubling`) and of the raw
nadir factors (the changes :func:`harness.physics.adding_doubling.slab_nadir_adding_doubling`
reports); then the seconds per slab of the hemispherical solver at each number
of points, and the peak RSS.  The table in
:mod:`harness.physics.adding_doubling`'s docstring is this output.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from peak_memory import PeakMemory  # noqa: E402

from harness.model.params import LeafParams  # noqa: E402
from harness.physics.adding_doubling import slab_adding_doubling, slab_nadir_adding_doubling  # noqa: E402


def convergence_study(
    quad_pts=(8, 16, 32, 64),
    g=(-0.9, -0.5, 0.0, 0.5, 0.9, 0.99),
    tau=(0.01, 0.1, 1.0, 5.0, 20.0),
    albedo=(0.1, 0.5, 0.9, 0.99, 1.0),
):
    """Largest absolute change of [R, T, R_nadir, T_nadir] per g when quad_pts doubles.

    Parameters
    ----------
    quad_pts : sequence of int
        Radau points per hemisphere, each twice the one before (2 to 64).
    g, tau, albedo : sequence of float
        The grid of slabs (unitless).

    Returns
    -------
    changes : dict
        ``{g: {(n, 2n): ndarray of 4 absolute changes (unitless)}}``.
    seconds : dict
        ``{n: wall seconds per slab of slab_adding_doubling}``.
    """
    gg, tt, aa = (a.ravel() for a in np.meshgrid(g, tau, albedo, indexing="ij"))
    params = LeafParams(sigma_a=(1.0 - aa) * tt, sigma_s=aa * tt, g=gg)
    fluxes, seconds = {}, {}
    for n in quad_pts:
        start = time.perf_counter()
        result = slab_adding_doubling(params, quad_pts=n)
        seconds[n] = (time.perf_counter() - start) / len(params)
        fluxes[n] = np.column_stack([result.reflectance, result.transmittance])
    changes = {float(gv): {} for gv in g}
    for a, b in zip(quad_pts[:-1], quad_pts[1:]):
        if b != 2 * a:
            raise ValueError(f"quad_pts must double at each step, got {a} -> {b}")
        nadir = slab_nadir_adding_doubling(params, quad_pts=b)
        change = np.column_stack([np.abs(fluxes[b] - fluxes[a]), nadir.reflectance_change,
                                  nadir.transmittance_change])
        for gv in g:
            changes[float(gv)][(a, b)] = change[gg == gv].max(axis=0)
    return changes, seconds


def main() -> None:
    with PeakMemory() as memory:
        changes, seconds = convergence_study()
    print("max |change| on doubling quad_pts: R, T_diffuse, R_nadir, T_nadir")
    for g, rows in changes.items():
        for (a, b), c in rows.items():
            print(f"g={g:+.2f} {a:3d}->{b:3d}  " + "  ".join(f"{x:.1e}" for x in c))
    for n, s in seconds.items():
        print(f"quad_pts {n:3d}: {1e3 * s:.1f} ms per slab")
    print(f"peak RSS {memory.peak_mib:.0f} MiB")


if __name__ == "__main__":
    main()
