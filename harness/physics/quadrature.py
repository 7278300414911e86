"""Quadrature rules over the direction cosine of one hemisphere, mu in [0, 1].

Two rules serve the radiative transfer here:

* Gauss-Legendre on (0, 1) ("double Gauss": one Gauss rule per hemisphere), for
  the successive orders (:mod:`harness.render.multiple_scattering`) and the
  first-order hemispherical fluxes (:mod:`harness.physics.single_scattering`).
  It does not contain mu = 1; the normal beam is handled separately.
* For a slab inside a dielectric face (:func:`dielectric_hemisphere_quadrature`):
  Gauss in the cone of directions trapped by total internal reflection, and the
  refraction of an outside Gauss rule in the cone that escapes, so that the
  radiance's jump at the critical angle falls between two sub-rules.
* Radau on [0, 1] with the fixed node mu = 1, for the adding-doubling solver
  (:mod:`harness.physics.adding_doubling`), whose normal incidence must be a
  quadrature direction.

References
----------
M. Abramowitz and I. A. Stegun (1964), Handbook of Mathematical Functions,
National Bureau of Standards, 25.4.29 (Gauss) and 25.4.31 (Radau).
J. B. Sykes (1951), "Approximate integration of the equation of transfer",
Mon. Not. R. Astron. Soc. 111, 377-386 (double Gauss).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre

__all__ = ["DielectricQuadrature", "dielectric_hemisphere_quadrature", "hemisphere_quadrature", "radau_quadrature"]


def hemisphere_quadrature(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre cosines on (0, 1) and their weights.

    Parameters
    ----------
    n : int
        Number of nodes (streams per hemisphere), >= 1.

    Returns
    -------
    mu : ndarray, shape (n,)
        Direction cosines, ascending, strictly inside (0, 1) (unitless).
    weight : ndarray, shape (n,)
        Weights summing to 1; ``sum(weight * f(mu))`` integrates ``f`` over
        (0, 1) exactly for polynomials of degree <= 2n - 1.

    References
    ----------
    Abramowitz and Stegun (1964), 25.4.29, mapped from (-1, 1) to (0, 1).
    """
    x, w = legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def radau_quadrature(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Radau cosines on [0, 1] with the last node at mu = 1, and their weights.

    Computed in the Legendre basis: on [-1, 1] with the fixed node -1 the free
    nodes are the roots of ``(P_{n-1} + P_n) / (1 + x)``, their weights
    ``1 / ((1 - x) P'_{n-1}(x)**2)`` and the fixed node's ``2 / n**2``; then
    ``nu = (1 - x) / 2``.  (iadpython 0.5.3's ``quadrature.radau`` uses the
    monomial basis, which loses the weights beyond 32 nodes.)

    Parameters
    ----------
    n : int
        Number of nodes, >= 2.

    Returns
    -------
    nu : ndarray, shape (n,)
        Direction cosines, ascending, ``nu[-1] == 1`` (unitless).
    weight : ndarray, shape (n,)
        Weights summing to 1, exact for polynomials of degree <= 2n - 2 on [0, 1].

    Raises
    ------
    ValueError
        If ``n < 2``.

    References
    ----------
    Abramowitz and Stegun (1964), 25.4.31.
    """
    if n < 2:
        raise ValueError(f"Radau quadrature needs n >= 2 points, got {n}")
    coef = np.zeros(n + 1)
    coef[n - 1] = coef[n] = 1.0
    roots = np.sort(legendre.legroots(coef).real)
    free = np.delete(roots, np.argmin(np.abs(roots + 1.0)))
    slope = legendre.legval(free, legendre.legder(np.eye(n)[n - 1]))
    x = np.concatenate(([-1.0], free))
    weight = np.concatenate(([2.0 / n**2], 1.0 / ((1.0 - free) * slope**2)))
    nu, weight = 0.5 * (1.0 - x), 0.5 * weight
    order = np.argsort(nu)
    return nu[order], weight[order]


@dataclass(frozen=True)
class DielectricQuadrature:
    """One hemisphere of directions inside a slab of index n, split at the critical angle.

    mu, weight : internal cosines (ascending) and weights, summing to 1 over (0, 1).
    escaping : which nodes lie in the cone that leaves the slab (the last ``outside.size``).
    outside, outside_weight : the Gauss rule in air that the escaping nodes refract from
        (Snell: ``1 - mu**2 = (1 - outside**2) / n**2``); ``outside_weight`` sums to 1.
    critical : cosine of the critical angle, ``sqrt(1 - 1 / n**2)`` (0 for n = 1).
    """

    mu: np.ndarray
    weight: np.ndarray
    escaping: np.ndarray
    outside: np.ndarray
    outside_weight: np.ndarray
    critical: float


def dielectric_hemisphere_quadrature(n_escaping: int, n_trapped: int, index: float) -> DielectricQuadrature:
    """Directions inside a slab of refractive index ``index`` (air outside).

    Inside the face, light beyond the critical angle is totally reflected, so the
    radiance jumps at ``mu_c = sqrt(1 - 1/n**2)``; one Gauss rule across the jump
    converges slowly.  Here ``n_trapped`` Gauss nodes cover (0, mu_c), and the
    escape cone (mu_c, 1) gets the refraction of ``n_escaping`` Gauss nodes in air:
    ``mu dmu = mu_out dmu_out / n**2``, so the internal weight of an escaping node
    is ``w_out mu_out / (n**2 mu)``.  Each escaping node is then the direction an
    outside detector sees through the face, and a flux that leaves the slab is
    integrated by the outside rule.

    Parameters
    ----------
    n_escaping, n_trapped : int
        Nodes in the escape cone (>= 1) and in the trapped cone (>= 1; ignored, 0
        nodes, for ``index == 1``).
    index : float
        Refractive index of the slab relative to the air, in [1, 3].

    Returns
    -------
    DielectricQuadrature

    References
    ----------
    S. A. Prahl (1995), "The adding-doubling method", in Optical-Thermal Response of
    Laser-Irradiated Tissue, Plenum, 101-129 (quadrature split at the critical angle).
    """
    if not (isinstance(index, (int, float, np.floating)) and np.isfinite(index) and 1.0 <= index <= 3.0):
        raise ValueError(f"refractive index must be a number in [1, 3], got {index!r}")
    for name, value in (("n_escaping", n_escaping), ("n_trapped", n_trapped)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    index = float(index)
    critical = float(np.sqrt(1.0 - 1.0 / index**2))
    outside, outside_weight = hemisphere_quadrature(n_escaping)
    escape_mu = np.sqrt(1.0 - (1.0 - outside**2) / index**2)
    escape_weight = outside_weight * outside / (index**2 * escape_mu)
    if critical > 0.0:
        x, w = hemisphere_quadrature(n_trapped)
        trapped_mu, trapped_weight = critical * x, critical * w
    else:
        trapped_mu = trapped_weight = np.empty(0)
    return DielectricQuadrature(
        mu=np.concatenate([trapped_mu, escape_mu]),
        weight=np.concatenate([trapped_weight, escape_weight]),
        escaping=np.concatenate([np.zeros(trapped_mu.size, bool), np.ones(escape_mu.size, bool)]),
        outside=outside,
        outside_weight=outside_weight,
        critical=critical,
    )
