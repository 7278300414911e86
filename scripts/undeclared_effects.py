"""Run the synthetic 'undeclared effect' suite of issue 5 and print its rates.

Each case of ``tests/test_closed_loop.py::CASES`` simulates a leaf with effects
the fit is not told about, adds white + correlated noise, runs
:func:`harness.closed_loop.closed_loop` from the declared base model and checks
which effects it adds.  Prints one line per case and the detection, false-claim
and unexplained rates.  Writes nothing unless ``--markdown PATH`` or ``--csv PATH``
is given.

    .venv/bin/python scripts/undeclared_effects.py [--step-nm 5] [--cv-blocks 5] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_closed_loop import CASES, rates, run_case  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-nm", type=float, default=5.0, help="wavelength step of the synthetic spectra")
    parser.add_argument("--cv-blocks", type=int, default=5, help="blocked-CV folds (0: BIC only)")
    parser.add_argument("--only", nargs="*", help="case names to run (default all)")
    parser.add_argument("--markdown", type=Path, help="write a markdown table here")
    parser.add_argument("--csv", type=Path, help="write a CSV table here")
    args = parser.parse_args(argv)
    cases = [c for c in CASES if not args.only or c.name in args.only]
    outcomes = []
    start = time.perf_counter()
    for case in cases:
        o = run_case(case, step_nm=args.step_nm, cv_blocks=args.cv_blocks)
        outcomes.append(o)
        print(f"{case.name:28s} undeclared={','.join(case.undeclared) or '-':32s} added={','.join(o.added) or '-':32s} "
              f"missed={','.join(o.missed) or '-':20s} false={','.join(o.false_claims) or '-':12s} "
              f"rmse={o.final_rmse:.4f} noise={o.noise_rmse:.4f} unexplained={o.unexplained} {o.seconds:.1f}s",
              flush=True)
    summary = rates(outcomes)
    print(f"cases {summary['cases']}  detection {summary['detection']:.3f}  false-claim {summary['false_claim']:.3f} "
          f"(nulls {summary['false_claim_nulls']:.3f})  unexplained {summary['unexplained']:.3f}  "
          f"{time.perf_counter() - start:.0f}s (step {args.step_nm:g} nm, cv folds {args.cv_blocks})")
    rows = [{"case": o.case.name, "undeclared": " ".join(o.case.undeclared), "added": " ".join(o.added),
             "missed": " ".join(o.missed), "false_claims": " ".join(o.false_claims),
             "final_rmse": f"{o.final_rmse:.5f}", "noise_rmse": f"{o.noise_rmse:.5f}",
             "unexplained": o.unexplained, "seconds": f"{o.seconds:.1f}"} for o in outcomes]
    if args.csv:
        with open(args.csv, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    if args.markdown:
        lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
        lines += ["| " + " | ".join(str(v) for v in row.values()) + " |" for row in rows]
        lines.append("")
        lines.append(", ".join(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}" for k, v in summary.items()))
        args.markdown.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
