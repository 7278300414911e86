"""Run the synthetic 'undeclared effect' suite and print its rates.

Each case of ``tests/test_closed_loop.py::CASES`` simulates a leaf with effects
the fit is not told about, adds white + correlated noise, runs
:func:`harness.loop.closed_loop.closed_loop` from the declared base model and checks
which effects it adds.  Prints one line per case and the detection, false-claim
and unexplained rates.  ``GAP_CASES`` (an undeclared effect left out of the loop's
library) are run too and reported apart: there the right answer is 'unexplained
residual' and no claim.  Writes nothing unless ``--out DIR`` (report.md, cases.csv, index.html
as in ``results/undeclared-effects/``), ``--markdown PATH`` or ``--csv PATH`` is given.

    .venv/bin/python scripts/undeclared_effects.py [--step-nm 5] [--cv-blocks 5] [--only NAME ...]
    .venv/bin/python scripts/undeclared_effects.py --out results/undeclared-effects
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_closed_loop import CASES, GAP_CASES, rates, run_case  # noqa: E402

from harness.report.html import write_index_html  # noqa: E402
from harness.report.tables import markdown_lines, write_csv  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-nm", type=float, default=5.0, help="wavelength step of the synthetic spectra")
    parser.add_argument("--cv-blocks", type=int, default=5, help="blocked-CV folds (0: BIC only)")
    parser.add_argument("--only", nargs="*", help="case names to run (default all)")
    parser.add_argument("--markdown", type=Path, help="write a markdown table here")
    parser.add_argument("--csv", type=Path, help="write a CSV table here")
    parser.add_argument("--out", type=Path, help="write report.md and cases.csv into this folder")
    parser.add_argument("--no-gaps", action="store_true", help="skip the library-gap cases")
    args = parser.parse_args(argv)
    cases = [c for c in CASES if not args.only or c.name in args.only]
    gaps = [] if args.no_gaps else [c for c in GAP_CASES if not args.only or c.name in args.only]
    outcomes = []
    start = time.perf_counter()
    for case in cases:
        o = run_case(case, step_nm=args.step_nm, cv_blocks=args.cv_blocks)
        outcomes.append(o)
        print(f"{case.name:28s} undeclared={','.join(case.undeclared) or '-':32s} added={','.join(o.added) or '-':32s} "
              f"missed={','.join(o.missed) or '-':20s} false={','.join(o.false_claims) or '-':12s} "
              f"rmse={o.final_rmse:.4f} noise={o.noise_rmse:.4f} unexplained={o.unexplained} {o.seconds:.1f}s",
              flush=True)
    gap_outcomes = []
    for case in gaps:
        o = run_case(case, step_nm=args.step_nm, cv_blocks=args.cv_blocks)
        gap_outcomes.append(o)
        print(f"{case.name:28s} library={','.join(case.library):20s} added={','.join(o.added) or '-':20s} "
              f"rmse={o.final_rmse:.4f} noise={o.noise_rmse:.4f} "
              f"{'unexplained residual' if o.unexplained else 'explained within noise'} {o.seconds:.1f}s", flush=True)
    wall = time.perf_counter() - start
    summary = rates(outcomes)
    print(f"cases {summary['cases']}  detection {summary['detection']:.3f}  false-claim {summary['false_claim']:.3f} "
          f"(nulls {summary['false_claim_nulls']:.3f})  unexplained {summary['unexplained']:.3f}  "
          f"{time.perf_counter() - start:.0f}s (step {args.step_nm:g} nm, cv folds {args.cv_blocks})")
    rows = [{"case": o.case.name, "undeclared": " ".join(o.case.undeclared), "added": " ".join(o.added),
             "missed": " ".join(o.missed), "false_claims": " ".join(o.false_claims),
             "final_rmse": f"{o.final_rmse:.5f}", "noise_rmse": f"{o.noise_rmse:.5f}",
             "unexplained": o.unexplained, "seconds": f"{o.seconds:.1f}"} for o in outcomes]
    if args.csv:
        write_csv(args.csv, list(rows[0]), [list(row.values()) for row in rows])
    if args.markdown:
        lines = markdown_lines(list(rows[0]), [list(row.values()) for row in rows])
        lines.append("")
        lines.append(", ".join(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}" for k, v in summary.items()))
        args.markdown.write_text("\n".join(lines) + "\n")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        gap_rows = [{"case": o.case.name, "undeclared": " ".join(o.case.undeclared),
                     "library": " ".join(o.case.library), "added": " ".join(o.added),
                     "false_claims": " ".join(o.false_claims), "final_rmse": f"{o.final_rmse:.5f}",
                     "noise_rmse": f"{o.noise_rmse:.5f}",
                     "verdict": "unexplained residual" if o.unexplained else "explained within noise",
                     "seconds": f"{o.seconds:.1f}"} for o in gap_outcomes]
        for name, table in (("cases.csv", rows), ("library_gaps.csv", gap_rows)):
            if table:
                write_csv(args.out / name, list(table[0]), [list(row.values()) for row in table])
        (args.out / "report.md").write_text(report_markdown(rows, gap_rows, summary, outcomes, args, argv, wall))
        write_index_html(args.out)  # the folder on one page; rebuilt alone by python -m harness report-html
    return 0


def _table(rows) -> list[str]:
    return markdown_lines(list(rows[0]), [[str(v) or "-" for v in row.values()] for row in rows])


def report_markdown(rows, gap_rows, summary, outcomes, args, argv, wall) -> str:
    undeclared = sum(len(o.case.undeclared) for o in outcomes)
    detected = sum(len(o.detected) for o in outcomes)
    claims = sum(bool(o.false_claims) for o in outcomes)
    unexplained = sum(o.unexplained for o in outcomes)
    nulls = [o for o in outcomes if not o.case.undeclared]
    command = "python scripts/undeclared_effects.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# The undeclared-effect suite",
        "",
        f"{len(outcomes)} synthetic leaves (`tests/test_closed_loop.py::CASES`): each simulated with effects the "
        "fit is not told about, plus white (0.003) and AR(1)-correlated (0.002, 0.95 per nm) noise, "
        f"400-2450 nm every {args.step_nm:g} nm; the loop (`harness.loop.closed_loop.closed_loop`, default "
        f"thresholds: delta-BIC < -10 and CV gain > 2 %, {args.cv_blocks} blocked-CV folds) runs from the "
        "declared base and may add any effect of the library.",
        "",
        f"Rerun: `{command}` ({wall:.0f} s on a shared 2-core machine).",
        "",
        *markdown_lines(["rate", "value", "definition"], [
            ["detection", f"{summary['detection']:.3f} ({detected}/{undeclared})",
             "undeclared effects the loop added / undeclared effects"],
            ["false claim", f"{summary['false_claim']:.3f} ({claims}/{len(outcomes)})",
             "cases where the loop added an effect that was not simulated / cases"],
            ["false claim, nulls only",
             f"{summary['false_claim_nulls']:.3f} ({sum(bool(o.false_claims) for o in nulls)}/{len(nulls)})",
             "the same over the cases with nothing undeclared"],
            ["unexplained", f"{summary['unexplained']:.3f} ({unexplained}/{len(outcomes)})",
             "cases whose final residual RMSE exceeds 1.2 x the RMS of the added noise"],
        ]),
        "",
        "## Cases",
        "",
        *_table(rows),
        "",
    ]
    if gap_rows:
        lines += [
            "## Library gaps: an effect left out of the library",
            "",
            "The leaf is simulated with `bandpass`, and the loop's library lacks it (`GAP_CASES`).  No effect of "
            "the library can explain the residual, so the right outcome is no claim and, when the residual is "
            "above the noise, the verdict 'unexplained residual' (final RMSE > 1.2 x noise RMS).",
            "",
            *_table(gap_rows),
            "",
            "Where the verdict is 'explained within noise' the fit absorbed the missing bandpass into the "
            f"concentrations (sampled every {args.step_nm:g} nm, a narrow unshifted slit changes little): "
            "the residual is at the noise level, so there is nothing left to explain, and no claim was made." if any(
                g["verdict"] != "unexplained residual" for g in gap_rows) else
            "Every gap case ends with an unexplained residual.",
            "",
        ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
