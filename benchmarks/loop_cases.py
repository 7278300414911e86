"""The closed loop, case by case: seconds per leaf, and whether another revision decides the same.

Run: python benchmarks/loop_cases.py [--model free-g] [--cases NAME,NAME,...] [--against DIR]

Runs the loop as ``python -m harness generalise`` runs it (adding-doubling engine, 5 nm, the
PROSPECT-D anchor, no calibrated retrieval) on cases of the synthetic suite
(:func:`harness.validate.synthetic_leaves.suite`, seed 0), one after the other in one
process, the slab tables built before the clock starts.  Prints each case's seconds, the
effects added, the verdict and the final noise ratio.

``--against DIR``: a checkout of another revision (``git worktree add DIR REV``).  Each tree
runs the cases twice in a child process (single-threaded: ``OMP_NUM_THREADS=1``), in the
order other, this, this, other, so that a drift of the machine's load falls on both alike;
printed side by side (mean of each tree's two runs), with the ratio of the seconds and
whether the effects and the verdict agree.

Not a timed test: the figures go to the README's performance table with the date, the
machine and this command.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

#: Twelve cases across the suite's engines and kinds (nulls, in-library instrument effects,
#: out-of-library ones), none of the slowest.
DEFAULT_CASES = ("prospect-5-011-null", "prospect-d-007-gain", "prospect-5-008-offset",
                 "prospect-d-013-stray_light_t", "prospect-5-026-offset", "prospect-d-031-stray_light_r",
                 "iadpython-006-bandpass", "iadpython-060-bandpass", "iadpython-039-gain+bandpass",
                 "iadpython-000-null", "iadpython-045-stray_light_rt", "prospect-5-059-gain+bandpass")


def run_cases(names, model: str) -> dict[str, dict]:
    """{case: {seconds, added, verdict, ratio}} for the loop in this process."""
    from harness.loop.generalisation import case_input, score_case
    from harness.loop.runner import LoopConfig, run_leaves
    from harness.validate.synthetic_leaves import suite

    cases = {c.name: c for c in suite(seed=0)}
    unknown = [n for n in names if n not in cases]
    if unknown:
        raise SystemExit(f"no such case in the suite: {unknown}")
    config = LoopConfig(step_nm=5.0, engine="adding-doubling", model=model, calibrated_retrieval=False)
    _build_tables()
    out = {}
    for name in names:
        start = time.perf_counter()
        result = run_leaves([case_input(cases[name])], config)[0]
        seconds = time.perf_counter() - start
        scored = score_case(cases[name], result)
        out[name] = {"seconds": seconds, "added": "+".join(scored.added) or "-", "verdict": scored.verdict,
                     "ratio": scored.ratio}
    return out


def _build_tables() -> None:
    """Read or build the slab tables at every g node before any clock starts."""
    import numpy as np

    from harness.loop.effects import simulate
    from harness.model.biochemistry import LeafBiochemistry
    from harness.physics.asymmetry_interpolation import G_NODES

    for g in G_NODES:
        simulate(LeafBiochemistry(g=g), np.array([500.0, 800.0]), ("multiple_scattering", "sphere_detection"))


def _child(root: Path, names, model: str) -> subprocess.Popen:
    code = (f"import sys, json; sys.path.insert(0, {str(root)!r}); sys.path.insert(1, {str(Path(__file__).parent)!r}); "
            f"import loop_cases; print(json.dumps(loop_cases.run_cases({list(names)!r}, {model!r})))")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"})


def _result(process: subprocess.Popen) -> dict:
    stdout, _ = process.communicate()
    if process.returncode:
        raise SystemExit(f"the child run failed (exit {process.returncode})")
    return json.loads(stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=("fixed-g", "free-g"), default="free-g")
    parser.add_argument("--cases", default=",".join(DEFAULT_CASES), help="comma-separated case names")
    parser.add_argument("--against", type=Path, default=None, help="a checkout of another revision")
    args = parser.parse_args()
    names = [n for n in args.cases.split(",") if n]
    here = Path(__file__).resolve().parent.parent
    print(f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}, model {args.model}")
    if args.against is None:
        for name, row in run_cases(names, args.model).items():
            print(f"{name:32s} {row['seconds']:7.1f} s  {row['added']:32s} {row['verdict']:24s} {row['ratio']:.4f}")
        return
    theirs_runs, mine_runs = [], []
    for order in ((args.against.resolve(), here), (here, args.against.resolve())):  # A B, then B A
        for root in order:
            (theirs_runs if root != here else mine_runs).append(_result(_child(root, names, args.model)))
    theirs = {n: {**theirs_runs[0][n], "seconds": statistics.median(r[n]["seconds"] for r in theirs_runs)}
              for n in names}
    mine = {n: {**mine_runs[0][n], "seconds": statistics.median(r[n]["seconds"] for r in mine_runs)} for n in names}
    stable = all(r[n]["added"] == runs[0][n]["added"] for runs in (theirs_runs, mine_runs) for r in runs for n in names)
    print(f"two runs a tree, in the order A B B A (seconds: their mean); each tree's runs decide alike: {stable}")
    print(f"{'case':32s} {str(args.against):>12s} {'this tree':>10s}  ratio  same effects and verdict  noise ratios")
    same = 0
    for name in names:
        a, b = theirs[name], mine[name]
        agree = a["added"] == b["added"] and a["verdict"] == b["verdict"]
        same += agree
        print(f"{name:32s} {a['seconds']:10.1f} s {b['seconds']:8.1f} s  x{a['seconds'] / b['seconds']:.2f}  "
              f"{'yes' if agree else 'NO: ' + a['added'] + ' / ' + b['added']:24s} {a['ratio']:.6f} / {b['ratio']:.6f}")
    ratio = statistics.median(a["seconds"] / b["seconds"] for a, b in zip(theirs.values(), mine.values()))
    print(f"median ratio x{ratio:.2f}; total {sum(r['seconds'] for r in theirs.values()):.0f} s vs "
          f"{sum(r['seconds'] for r in mine.values()):.0f} s; {same} of {len(names)} cases decided the same")


if __name__ == "__main__":
    main()
