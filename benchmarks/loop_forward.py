"""The closed loop's forward model, call by call: what a fit pays per evaluation.

Run: python benchmarks/loop_forward.py [--repeats 7] [--calls 200] [--against DIR]

Medians over ``--repeats`` of the mean wall time of ``--calls`` calls of
:func:`harness.loop.effects.simulate` at the loop's default grid (400-2450 nm at 5 nm,
411 wavelengths), adding-doubling tables interpolated in g (g 0.62, between nodes),
for the effect sets a fit evaluates: single scattering (the baseline), the slab
(multiple scattering + sphere), the slab with the surface, with two layers, and the
pile of plates.  Each repeat changes the chlorophyll, as a fit's Jacobian changes one
parameter, so no call repeats the previous leaf.

``--against DIR``: a checkout of another revision (``git worktree add DIR REV``), timed
by the same script in a child process, alternating with this one, so that both figures
share the machine's load; printed side by side with their ratio.

Not a timed test: the figures go to the README's performance table with the date,
the machine and this command.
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

CASES = {
    "single scattering": ("sphere_detection",),
    "slab": ("multiple_scattering", "sphere_detection"),
    "slab + surface": ("multiple_scattering", "sphere_detection", "surface"),
    "slab + two layers + surface": ("multiple_scattering", "sphere_detection", "two_layer", "surface"),
    "pile of plates": ("multiple_scattering", "sphere_detection", "plate_stack"),
}


def time_cases(repeats: int, calls: int) -> dict[str, float]:
    """{case: median over repeats of the mean ms per call} in this process."""
    import numpy as np

    from harness.loop.effects import simulate
    from harness.model.biochemistry import LeafBiochemistry

    wl = np.arange(400.0, 2451.0, 5.0)
    out = {}
    for name, effects in CASES.items():
        simulate(LeafBiochemistry(g=0.62), wl, effects)  # tables built or read before timing
        means = []
        for k in range(repeats):
            leaf = LeafBiochemistry(g=0.62, chlorophyll=40.0 + k)
            start = time.perf_counter()
            for _ in range(calls):
                simulate(leaf, wl, effects)
            means.append((time.perf_counter() - start) / calls * 1e3)
        out[name] = statistics.median(means)
    return out


def _child(root: Path, repeats: int, calls: int) -> dict[str, float]:
    code = (f"import sys, json; sys.path.insert(0, {str(root)!r}); sys.path.insert(1, {str(Path(__file__).parent)!r}); "
            f"import loop_forward; print(json.dumps(loop_forward.time_cases({repeats}, {calls})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env={**os.environ, "PYTHONPATH": str(root)})
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--against", type=Path, default=None, help="a checkout of another revision")
    args = parser.parse_args()
    here = Path(__file__).resolve().parent.parent
    print(f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    if args.against is None:
        for name, ms in time_cases(args.repeats, args.calls).items():
            print(f"{name:32s} {ms:7.3f} ms per call")
        return
    mine, theirs = [], []
    for _ in range(2):  # alternating, so that both see the same load
        theirs.append(_child(args.against.resolve(), args.repeats, args.calls))
        mine.append(_child(here, args.repeats, args.calls))
    print(f"{'':32s} {str(args.against):>12s} {'this tree':>12s}  ratio  (ms per call, two alternating runs)")
    for name in CASES:
        a = [r[name] for r in theirs]
        b = [r[name] for r in mine]
        print(f"{name:32s} {'/'.join(f'{x:.2f}' for x in a):>12s} {'/'.join(f'{x:.2f}' for x in b):>12s}  "
              f"x{statistics.median(a) / statistics.median(b):.1f}")


if __name__ == "__main__":
    main()
