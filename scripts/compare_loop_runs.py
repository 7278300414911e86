"""Two closed-loop runs on the leaves they share: spectra, verdicts and retrieval beside PROSPECT-D.

Reads ``leaves.csv`` of each run folder (``python -m harness loop``) and the ANGERS
measurements of the same leaves, and prints, per run, the median spectral RMSE of the
final fit, the median noise ratio and the explained count, then the retrieval RMSE and
R^2 of Cab, Car, EWT and LMA for each run's final fit and for the PROSPECT-D anchor of
the first run (the anchor does not depend on the loop's model).  Writes nothing.

    .venv/bin/python scripts/compare_loop_runs.py results/loop-angers-free-g results/loop-angers \
        --angers ../shared/data/angers
"""

from __future__ import annotations

import argparse
import csv
import statistics
from pathlib import Path

from harness.io.spectra import read_angers
from harness.loop.closed_loop import retrieval_summary
from harness.loop.runner import QUANTITIES, LeafInput


def _leaves(run: Path) -> dict[str, dict[str, str]]:
    with open(run / "leaves.csv", newline="") as f:
        return {row["leaf"]: row for row in csv.DictReader(f)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs=2, help="two loop run folders")
    parser.add_argument("--angers", type=Path, required=True, help="the ANGERS folder (the measured biochemistry)")
    args = parser.parse_args(argv)
    runs = {run.name: _leaves(run) for run in args.runs}
    common = sorted(set.intersection(*(set(rows) for rows in runs.values())))
    if not common:
        parser.error("the two runs share no leaf")
    truth = {s.sample_id: LeafInput.from_spectra(s).truth for s in read_angers(args.angers) if s.sample_id in common}
    print(f"{len(common)} leaves in both runs")
    print("| run | RMSE R | RMSE T | noise ratio | explained |\n|---|---|---|---|---|")
    for name, rows in runs.items():
        def median(column):
            return statistics.median(float(rows[leaf][column]) for leaf in common)
        explained = sum(rows[leaf]["verdict"].startswith("explained") for leaf in common)
        print(f"| {name} | {median('rmse_R_final'):.4f} | {median('rmse_T_final'):.4f} | "
              f"{median('noise_ratio'):.2f} | {explained} of {len(common)} |")
    anchor_rows = next(iter(runs.values()))
    print(f"| PROSPECT-D | {statistics.median(float(anchor_rows[leaf]['rmse_R_anchor']) for leaf in common):.4f} | "
          f"{statistics.median(float(anchor_rows[leaf]['rmse_T_anchor']) for leaf in common):.4f} | | |")
    print("\n| quantity | " + " | ".join(list(runs) + ["PROSPECT-D"]) + " |\n" + "|---" * (len(runs) + 2) + "|")
    for q in QUANTITIES:
        measured = [truth[leaf][q] for leaf in common]
        columns = [(rows, f"{q}_final") for rows in runs.values()] + [(anchor_rows, f"{q}_anchor")]
        cells = []
        for rows, column in columns:
            s = retrieval_summary([float(rows[leaf][column]) for leaf in common], measured)
            cells.append(f"{s['rmse']:.4g} (R^2 {s['r2']:.2f})")
        print(f"| {q} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
