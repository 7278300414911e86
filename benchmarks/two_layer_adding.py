"""How far the loop's two-layer effect is from exact adding-doubling of the two layers.

The ``two_layer`` effect combines the layers' hemispherical fluxes with the light between
them taken as diffuse (:func:`harness.physics.plate.add_layers`).  The reference keeps that
light's angular distribution: the layers' reflection and transmission matrices added by
iadpython (:func:`harness.physics.adding_doubling.stacked_slabs_fluxes`).  Both use the same
exact adding-doubling layers, so the difference is the adding's alone.

Leaves drawn like the loop's: whole-leaf absorption depth 0.005-5 and scattering depth 0.5-8
(log-uniform), absorption and scattering shares of the top layer 0.1-0.9, at several g.
Prints the median, 95th percentile and largest absolute difference of R and T per g.

    python benchmarks/two_layer_adding.py [--leaves 40] [--seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from harness.model.params import LeafParams
from harness.physics.adding_doubling import stacked_slabs_fluxes
from harness.physics.plate import Body, add_layers
from harness.physics.slab_table import adding_doubling_optics

G_VALUES = (0.0, 0.3, 0.5, 0.7, 0.85)


def differences(g: float, leaves: int, rng: np.random.Generator) -> np.ndarray:
    """|flux adding - exact| of R and T, shape (leaves, 2)."""
    tau_a = np.exp(rng.uniform(np.log(0.005), np.log(5.0), leaves))
    tau_s = np.exp(rng.uniform(np.log(0.5), np.log(8.0), leaves))
    fa, fs = rng.uniform(0.1, 0.9, (2, leaves))
    top_a, top_s, low_a, low_s = fa * tau_a, fs * tau_s, (1 - fa) * tau_a, (1 - fs) * tau_s
    top = adding_doubling_optics(LeafParams(top_a, top_s, g, 1.0))
    low = adding_doubling_optics(LeafParams(low_a, low_s, g, 1.0))
    body = add_layers(Body.from_slab(top), Body.from_slab(low))
    adding = np.column_stack([body.r, body.t_diffuse + body.t_direct])
    tau = np.column_stack([top_a + top_s, low_a + low_s])
    albedo = np.column_stack([top_s, low_s]) / tau
    return np.abs(adding - stacked_slabs_fluxes(g, tau, albedo))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--leaves", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print(f"{'g':>5} {'R median':>9} {'R p95':>7} {'R max':>7} {'T median':>9} {'T p95':>7} {'T max':>7}")
    for g in G_VALUES:
        d = differences(g, args.leaves, rng)
        q = np.percentile(d, [50, 95, 100], axis=0)
        print(f"{g:5.2f} {q[0, 0]:9.4f} {q[1, 0]:7.4f} {q[2, 0]:7.4f} {q[0, 1]:9.4f} {q[1, 1]:7.4f} {q[2, 1]:7.4f}")


if __name__ == "__main__":
    main()
