"""Which part of the slab model misses an independent engine's leaf: the slab or its faces?

One iadpython leaf (``harness.validate.synthetic_leaves``, noise-free, 400-2450 nm
every 5 nm) is made four ways -- index-matched (n = 1) or with n = 1.45 faces, at
g = 0.5 and at its own g -- and fitted with the closed loop's model: the declared
base (multiple scattering + sphere) with g fixed at 0.5 or free, and with the
`surface` effect (PROSPECT's plate formulas, alpha and the index scale free).
Prints the RMSE of each fit and the fitted g.  Writes nothing.

    .venv/bin/python scripts/boundary_diagnosis.py [--seed 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from harness.loop.closed_loop import fit_leaf
from harness.model.biochemistry import DEFAULT_FREE, FREE_G
from harness.validate.synthetic_leaves import draw_leaf, iadpython_leaf

BASE = ("multiple_scattering", "sphere_detection")
MODELS = (("base, g 0.5", BASE, DEFAULT_FREE), ("base, g free", BASE, FREE_G),
          ("base + surface, g and index scale free", BASE + ("surface",), FREE_G + ("surface.n_scale",)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=5, help="seed of the drawn leaf (default 5)")
    args = parser.parse_args(argv)
    truth = draw_leaf("iadpython", np.random.default_rng(args.seed))
    wl = np.arange(400.0, 2451.0, 5.0)
    print(f"leaf: {', '.join(f'{k} {v:.4g}' for k, v in truth.items())}")
    print("| faces n | true g | model | RMSE R | RMSE T | fitted g | s |")
    print("|---|---|---|---|---|---|---|")
    for n in (1.0, 1.45):
        for g in (0.5, truth["g"]):
            # iadpython's stock Radau rule limits index-matched slabs to 24 points
            grid, r, t = iadpython_leaf(dict(truth, n=n, g=g), quad_pts=24 if n == 1.0 else 32)[:3]
            r, t = np.interp(wl, grid, r), np.interp(wl, grid, t)
            for label, effects, free in MODELS:
                start = time.perf_counter()
                fit = fit_leaf(wl, r, t, effects, free=free)
                print(f"| {n:g} | {g:.2f} | {label} | {fit.rmse_r:.4f} | {fit.rmse_t:.4f} | {fit.leaf.g:.2f} | "
                      f"{time.perf_counter() - start:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
