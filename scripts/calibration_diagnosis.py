"""Which published calibration of the specific absorption coefficients do measured leaves follow?

``--leaves`` ANGERS leaves spread evenly over the ids (400-2450 nm every 5 nm) are fitted with the
free-g slab the loop ends with on most of them (multiple scattering, sphere, surface, two
layers; g and the surface's index scale free), once with PROSPECT-D's coefficients and once
with ``coefficient_blend`` (PROSPECT-D's and PROSPECT-5's coefficients and n(lambda) blended by
a fitted weight, :mod:`harness.loop.effects`).  Prints per leaf the RMSE in R and T, the
blocked cross-validated RMSE (25 nm blocks left out in turn: what the blend predicts at
wavelengths it was not fitted on), the fitted weight and chlorophyll against the measured,
then the medians and the chlorophyll RMSE.  Writes nothing.

    .venv/bin/python scripts/calibration_diagnosis.py --angers ../shared/data/angers [--leaves 10]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from harness.io.spectra import read_angers
from harness.loop.closed_loop import ADAPTIVE_FREE, blocked_cv_rmse, fit_leaf
from harness.loop.runner import LeafInput, LoopConfig, every_kth, select_wavelengths

SLAB = ("multiple_scattering", "sphere_detection", "surface", "two_layer")
MODELS = (("PROSPECT-D", SLAB), ("blend", SLAB + ("coefficient_blend",)))
WEIGHT = "coefficient_blend.prospect5_weight"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--angers", required=True, type=Path, help="ANGERS folder (metadata.csvy, spectra/)")
    parser.add_argument("--leaves", type=int, default=10, help="leaves, spread evenly over the ids (default 10)")
    args = parser.parse_args(argv)
    ids = every_kth(sorted(p.stem for p in (args.angers / "spectra").glob("*.csvy")), args.leaves)
    config = LoopConfig(model="free-g", engine="adding-doubling")
    print("| leaf | Cab measured | model | RMSE R | RMSE T | CV RMSE | weight | Cab fitted | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    summary = {name: {"cv": [], "cab": [], "weight": []} for name, _ in MODELS}
    measured = []
    for spectra in read_angers(args.angers, ids):
        leaf = LeafInput.from_spectra(spectra)
        use = select_wavelengths(leaf.wavelength_nm, config,
                                 valid=np.isfinite(leaf.reflectance) & np.isfinite(leaf.transmittance))
        wl, r, t = leaf.wavelength_nm[use], leaf.reflectance[use], leaf.transmittance[use]
        measured.append(leaf.truth["Cab"])
        for name, effects in MODELS:
            start = time.perf_counter()
            fit = fit_leaf(wl, r, t, effects, free=ADAPTIVE_FREE)
            cv = blocked_cv_rmse(wl, r, t, effects, free=ADAPTIVE_FREE, start=fit.leaf, effect_start=fit.effect_params)
            weight = fit.effect_params.get(WEIGHT, float("nan"))
            for key, value in (("cv", cv), ("cab", fit.leaf.chlorophyll), ("weight", weight)):
                summary[name][key].append(value)
            print(f"| {leaf.sample_id} | {leaf.truth['Cab']:.1f} | {name} | {fit.rmse_r:.4f} | {fit.rmse_t:.4f} | "
                  f"{cv:.4f} | {weight:.2f} | {fit.leaf.chlorophyll:.1f} | {time.perf_counter() - start:.0f} |", flush=True)
    measured = np.array(measured, dtype=float)
    cv_d, cv_b = (np.array(summary[name]["cv"]) for name, _ in MODELS)
    weights = np.array(summary["blend"]["weight"])
    print(f"\n{measured.size} leaves.  CV RMSE lower with the blend on {int(np.sum(cv_b < cv_d))}; "
          f"median CV RMSE {np.median(cv_d):.4f} (PROSPECT-D) and {np.median(cv_b):.4f} (blend), "
          f"median ratio {np.median(cv_b / cv_d):.3f}.  Weight: median {np.median(weights):.2f}, "
          f"at the bound 1 on {int(np.sum(weights > 0.995))}, below 0.5 on {int(np.sum(weights < 0.5))}.")
    for name, _ in MODELS:
        error = np.array(summary[name]["cab"]) - measured
        print(f"Cab RMSE {name}: {np.sqrt(np.nanmean(error ** 2)):.2f} ug/cm2 (bias {np.nanmean(error):+.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
