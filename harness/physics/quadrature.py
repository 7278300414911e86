"""Quadrature rules over the direction cosine of one hemisphere, mu in [0, 1].

Two rules serve the radiative transfer here:

* Gauss-Legendre on (0, 1) ("double Gauss": one Gauss rule per hemisphere), for
  the successive orders (:mod:`harness.render.multiple_scattering`) and the
  first-order hemispherical fluxes (:mod:`harness.physics.single_scattering`).
  It does not contain mu = 1; the normal beam is handled separately.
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

import numpy as np
from numpy.polynomial import legendre

__all__ = ["hemisphere_quadrature", "radau_quadrature"]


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
