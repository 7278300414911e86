"""The anchors of the performance table, in one run: PROSPECT-D, adding-doubling and this model.

Run: python benchmarks/anchors.py [--repeats 5]

Medians over ``--repeats`` of the wall time of one leaf spectrum, 400-2500 nm at 1 nm
(2,101 wavelengths), by

* PROSPECT-D (``prosail.run_prospect``, the default leaf of prosail's docstring);
* exact adding-doubling slab by slab (iadpython through
  :func:`harness.physics.slab_table.adding_doubling_optics`, 32 points), the same slabs
  as this model's default leaf;
* this model through :func:`harness.api.run_leaf` with the adding-doubling table and
  with POV-Ray's rendered table (tables built or read from the cache before timing);
* the exact dielectric faces (:class:`harness.physics.dielectric_slab.DielectricSlabTable`)
  and their solver slab by slab.

Not a timed test: the figures go to the README's performance table with the date,
the machine and this command.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np


def median_seconds(fn, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return statistics.median(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)

    import prosail

    from harness.api import run_leaf
    from harness.model.biochemistry import LeafBiochemistry, leaf_params
    from harness.model.prospect_coefficients import read_prospect_d
    from harness.physics.dielectric_slab import DielectricSlabTable, dielectric_slab
    from harness.physics.slab_table import adding_doubling_optics

    table = read_prospect_d()
    slabs = leaf_params(LeafBiochemistry(), table.at(np.arange(400.0, 2501.0)))
    tau, albedo = slabs.optical_thickness, slabs.albedo
    faces = DielectricSlabTable()
    run_leaf(40, 8, 0, 0.012, 0.005, engine="adding-doubling")  # tables into memory
    run_leaf(40, 8, 0, 0.012, 0.005, engine="povray")
    faces(tau, albedo, 0.5, 1.45)
    rows = {
        "PROSPECT-D, prosail.run_prospect, one leaf": median_seconds(
            lambda: prosail.run_prospect(1.5, 40, 8, 0, 0.012, 0.005), args.repeats),
        "adding-doubling slab by slab (iadpython, 32 points), one leaf": median_seconds(
            lambda: adding_doubling_optics(slabs), max(1, args.repeats // 5)),
        "this model, run_leaf, adding-doubling table": median_seconds(
            lambda: run_leaf(40, 8, 0, 0.012, 0.005, engine="adding-doubling"), args.repeats),
        "this model, run_leaf, POV-Ray rendered table": median_seconds(
            lambda: run_leaf(40, 8, 0, 0.012, 0.005, engine="povray"), args.repeats),
        "exact dielectric faces, table": median_seconds(lambda: faces(tau, albedo, 0.5, 1.45), args.repeats),
        "exact dielectric faces, iadpython slab by slab": median_seconds(
            lambda: dielectric_slab(tau, albedo, 0.5, 1.45), max(1, args.repeats // 5)),
    }
    print(f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} CPUs; 2,101 wavelengths")
    for label, seconds in rows.items():
        print(f"| {label} | {seconds * 1e3:.1f} ms |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
