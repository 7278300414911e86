"""Is an isotropic source with the similarity-reduced sigma_s (1 - g) good enough?

Run: python benchmarks/isotropic_similarity.py
POV-Ray emission is isotropic.  Two ways to carry anisotropic scattering in the
successive orders, both rendered by POV-Ray and compared with adding-doubling
(hemispherical R and diffuse T, the same slab):

* exact angles (the harness): one tile per direction, delta-M phase function;
* isotropic similarity: g -> 0 with sigma_s -> sigma_s (1 - g), the delta part
  (fraction g) left in the unscattered beam (van de Hulst's similarity relation).
"""

from __future__ import annotations

import numpy as np

from harness.physics.adding_doubling import slab_adding_doubling
from harness.render.multiple_scattering import successive_orders
from harness.model.params import LeafParams


def main() -> None:
    tau, albedo, g = (a.ravel() for a in np.meshgrid([1.0, 5.0], [0.9, 0.99], [0.5, 0.9], indexing="ij"))
    params = LeafParams(tau * (1 - albedo), tau * albedo, g)
    similar = LeafParams(params.sigma_a, params.sigma_s * (1 - g), 0.0)
    exact = slab_adding_doubling(params)
    angles = successive_orders(params).hemispherical
    iso = successive_orders(similar).hemispherical
    # the similarity problem's extinction is sigma_a + sigma_s (1 - g): light it leaves unscattered
    # beyond exp(-tau) counts as forward-scattered diffuse transmittance
    iso_t = iso.transmittance + np.exp(-similar.optical_thickness) - np.exp(-tau)
    print("| tau | albedo | g | R AD | R angles - AD | R isotropic - AD | T AD | T angles - AD | T isotropic - AD |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i in range(tau.size):
        print(f"| {tau[i]:g} | {albedo[i]:g} | {g[i]:g} | {exact.reflectance[i]:.4f} | "
              f"{angles.reflectance[i] - exact.reflectance[i]:+.4f} | {iso.reflectance[i] - exact.reflectance[i]:+.4f} | "
              f"{exact.transmittance[i]:.4f} | {angles.transmittance[i] - exact.transmittance[i]:+.4f} | "
              f"{iso_t[i] - exact.transmittance[i]:+.4f} |")


if __name__ == "__main__":
    main()
