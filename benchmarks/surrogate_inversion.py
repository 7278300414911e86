"""Inversion without a model call against the optimisation: one leaf at 1 nm, multiple scattering.

Run: python benchmarks/surrogate_inversion.py [--angers DIR --leaf ID] [--repeats 3]

The model is the reproduction's multiple-scattering table from rendered orders
(:func:`harness.fit.reproduce.forward_model`, ``--multiple-model table``: read
from this machine's render cache, about 560 s to render into an empty one), the
model HyperBlend's optimisation and its fast methods invert.  For each
parameterisation, on every wavelength of the leaf (400-2450 nm at 1 nm; the
embedded PROSPECT-D leaf without ``--angers``):

* the optimisation: the batched Levenberg-Marquardt from the grid start
  (``invert(..., start=RenderedGrid)``), timed over ``--repeats`` runs;
* the inverse table (:class:`harness.fit.inverse_table.InverseTable`) built once
  on the same model, then timed over ``PREDICTION_REPEATS`` (9) predictions of the whole leaf.

Printed: medians, the time ratio (optimisation over prediction: the time to the
parameters), the build time, and both methods' RMSE in R and T with the
parameters put back through the model, and the error ratio hypot(RMSE R, RMSE T).
HyperBlend 0.2 reports about 200x at 2-4x the error.

Not a timed test: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from inversion_speed import load_leaf  # noqa: E402

from harness.fit.inverse_table import InverseTable  # noqa: E402
from harness.fit.inversion import RenderedGrid, invert  # noqa: E402
from harness.fit.reproduce import ReproduceConfig, forward_model  # noqa: E402
from harness.fit.surfaces import PREDICTION_REPEATS  # noqa: E402
from harness.model.hyperblend import parameterisation as get_parameterisation  # noqa: E402


def errors(model, p, x, r, t) -> tuple[float, float]:
    out = model(p.to_leaf(x))
    er, et = np.asarray(out.reflectance) - r, np.asarray(out.transmittance) - t
    return float(np.sqrt(np.nanmean(er**2))), float(np.sqrt(np.nanmean(et**2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--angers", help="ANGERS folder (default: the embedded PROSPECT-D leaf)")
    ap.add_argument("--leaf", help="ANGERS sample id (default: the first)")
    ap.add_argument("--repeats", type=int, default=3, help=f"optimisation runs (the prediction runs {PREDICTION_REPEATS} times)")
    args = ap.parse_args(argv)
    # the inversion benchmark's leaf: every 1 nm of 400-2450 nm
    leaf_id, _, r, t = load_leaf(argparse.Namespace(angers=args.angers, leaf=args.leaf, wl_min=400.0, wl_max=2450.0,
                                                    step=1.0))
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, leaf {leaf_id}: "
          f"{r.size} wavelengths")
    start = time.perf_counter()
    model = forward_model("multiple", ReproduceConfig())
    print(f"multiple-scattering table: {time.perf_counter() - start:.0f} s to build or read")
    for name in ("hyperblend", "physical"):
        p = get_parameterisation(name)
        grid = RenderedGrid.build(p, model=model)
        fit_s, fit = [], None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            fit = invert(r, t, p, model=model, start=grid)
            fit_s.append(time.perf_counter() - t0)
        table = InverseTable.build(p, model=model)
        predict_s, x = [], None
        for _ in range(PREDICTION_REPEATS):
            t0 = time.perf_counter()
            x = table(r, t)
            predict_s.append(time.perf_counter() - t0)
        opt, fast = statistics.median(fit_s), statistics.median(predict_s)
        e_opt, e_fast = errors(model, p, fit.x, r, t), errors(model, p, x, r, t)
        ratio = np.hypot(*e_fast) / max(np.hypot(*e_opt), 1e-12)
        print(f"{name}: optimisation {opt:.3f} s (runs {', '.join(f'{s:.3f}' for s in fit_s)}), RMSE R {e_opt[0]:.2e}, "
              f"T {e_opt[1]:.2e}; inverse table {fast * 1e3:.2f} ms ({table.build_s:.0f} s to build, "
              f"{table.evaluations:,} evaluations), RMSE R {e_fast[0]:.2e}, T {e_fast[1]:.2e}, "
              f"{table.inside(r, t).mean():.1%} inside; x{opt / fast:.0f} faster to the parameters, "
              f"error ratio {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
