"""Leaf parameterisations for the per-wavelength fit, and how HyperBlend's four map onto three.

Two parameterisations of the same homogeneous slab are offered to
:mod:`harness.fit.inversion`:

``PHYSICAL`` -- (sigma_a, sigma_s, g)
    Absorption and scattering coefficients (1/length) of a leaf of thickness
    :data:`LEAF_THICKNESS` and the Henyey-Greenstein asymmetry g.  Search box:
    sigma in [0, :data:`DENSITY_SCALE`] (optical depth 0-6 each, total up to 12),
    g in [0, 0.99].

``HYPERBLEND`` -- (ad, sd, ai, mf), each in [0, 1]
    HyperBlend 0.2's absorption density, scattering density, scattering
    anisotropy and mix factor.  Its renderable values are::

        sigma_a = mf * ad * 3000        sigma_s = (1 - mf) * sd * 3000
        g = clip(2 (ai - 0.5), 0, 1)    on a leaf 0.002 thick

    so tau_a = 6 mf ad and tau_s = 6 (1 - mf) sd (mix factor 0: pure scattering).

Four onto three
---------------
Everything the renderer sees is q = (tau_a, tau_s, g).  The map
(ad, sd, ai, mf) -> q has these properties (:func:`degeneracy`):

* (ad, sd, mf) -> (tau_a, tau_s) is 3 -> 2.  Its Jacobian
  6 [[mf, 0, ad], [0, 1-mf, -sd]] has rank 2 wherever ad, sd, mf are not all at
  corners, with the null direction (-ad (1-mf), mf sd, mf (1-mf)).  Each leaf is
  a whole curve (a *fibre*) of HyperBlend points, ad = tau_a / (6 mf),
  sd = tau_s / (6 (1-mf)) for mf in [tau_a/6, 1 - tau_s/6] (:func:`fibre`).
* The image is the triangle tau_a + tau_s <= 6, not the square [0, 6]^2: each
  depth reaches 6 only when the other is 0 (mf = 1 or mf = 0).  ``PHYSICAL``'s
  box is larger.
* ai in [0, 0.5] all give g = 0 and ai >= 0.995 all give g = 0.99 (POV-Ray's
  limit; HyperBlend clips at 1): flat stretches where the derivative is zero.
  The optimiser therefore searches ai in [0.5, 0.995] (:attr:`search_lower`),
  which loses no leaf and never starts in a dead zone.

On top of that, R and T are two numbers and q has three: even ``PHYSICAL`` is
underdetermined by one dimension, ``HYPERBLEND`` by two.  What the optimiser does
with this is described in :mod:`harness.fit.inversion`: its Levenberg-Marquardt steps
have no component along the null directions to first order, and a weak prior
toward the starting point picks the point of the solution set nearest to it, so
the starting guess chooses which of the equivalent parameter sets is returned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.model.params import MAX_ABS_ASYMMETRY, LeafParams

__all__ = [
    "DENSITY_SCALE",
    "Degeneracy",
    "HYPERBLEND",
    "HyperBlendParameterisation",
    "LEAF_THICKNESS",
    "MAX_DEPTH",
    "MAX_G",
    "PARAMETERISATIONS",
    "PHYSICAL",
    "PHYSICAL_SCALE",
    "Parameterisation",
    "PhysicalParameterisation",
    "degeneracy",
    "fibre",
    "hyperblend_to_leaf",
    "parameterisation",
    "physical_to_leaf",
]

#: HyperBlend 0.2's density scale: sigma = density * 3000 (1/length).
DENSITY_SCALE = 3000.0
#: HyperBlend's leaf thickness (same length unit as 1/DENSITY_SCALE).
LEAF_THICKNESS = 0.002
#: Largest optical depth of either kind: DENSITY_SCALE * LEAF_THICKNESS = 6.
MAX_DEPTH = DENSITY_SCALE * LEAF_THICKNESS
#: Largest g rendered (POV-Ray's Henyey-Greenstein limit; HyperBlend clips at 1).
MAX_G = MAX_ABS_ASYMMETRY
#: Scale of each physical coordinate q = (tau_a, tau_s, g): finite-difference steps are relative to it.
PHYSICAL_SCALE = np.array([MAX_DEPTH, MAX_DEPTH, 1.0])


class Parameterisation:
    """A way of writing the slab as n bounded numbers x; maps them to q = (tau_a, tau_s, g).

    Attributes
    ----------
    name : short identifier ("hyperblend", "physical").
    names : the n parameter names.
    lower, upper : nominal bounds of each parameter, shape (n,).
    search_lower, search_upper : the box the optimiser searches, inside the nominal one.
    thickness : leaf thickness given to :class:`LeafParams`.
    """

    name: str
    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    search_lower: np.ndarray
    search_upper: np.ndarray
    thickness: float = LEAF_THICKNESS

    @property
    def size(self) -> int:
        return len(self.names)

    def physical(self, x) -> np.ndarray:
        """(N, 3) optical depths and asymmetry q = (tau_a, tau_s, g) of (N, n) parameters x."""
        raise NotImplementedError

    def physical_jacobian(self, x) -> np.ndarray:
        """(N, 3, n) derivative dq/dx (inside the search box)."""
        raise NotImplementedError

    def from_physical(self, q) -> np.ndarray:
        """(N, n) parameters x with physical(x) == q (one canonical preimage)."""
        raise NotImplementedError

    def to_leaf(self, x) -> LeafParams:
        """The N slabs that x describes, ready for :func:`harness.render.forward.forward`."""
        return physical_to_leaf(self.physical(x), self.thickness)

    def clip(self, x) -> np.ndarray:
        """x clipped into the search box."""
        return np.clip(_as_2d(x, self.size), self.search_lower, self.search_upper)

    def __repr__(self) -> str:
        return f"<parameterisation {self.name}: {', '.join(self.names)}>"


class HyperBlendParameterisation(Parameterisation):
    """HyperBlend 0.2's (ad, sd, ai, mf), each in [0, 1]; see the module docstring."""

    name = "hyperblend"
    names = ("ad", "sd", "ai", "mf")
    lower = np.zeros(4)
    upper = np.ones(4)
    search_lower = np.array([0.0, 0.0, 0.5, 0.0])
    search_upper = np.array([1.0, 1.0, 0.5 + MAX_G / 2.0, 1.0])
    #: HyperBlend's fallback starting guess (its ``hard_coded_starting_guess``).
    default_start = np.array([0.28, 0.43, 0.55, 0.28])

    def physical(self, x) -> np.ndarray:
        ad, sd, ai, mf = _as_2d(x, 4).T
        return np.column_stack(
            [mf * ad * MAX_DEPTH, (1.0 - mf) * sd * MAX_DEPTH, np.clip(2.0 * (ai - 0.5), 0.0, MAX_G)]
        )

    def physical_jacobian(self, x) -> np.ndarray:
        ad, sd, ai, mf = _as_2d(x, 4).T
        jac = np.zeros((ad.size, 3, 4))
        jac[:, 0, 0] = MAX_DEPTH * mf
        jac[:, 0, 3] = MAX_DEPTH * ad
        jac[:, 1, 1] = MAX_DEPTH * (1.0 - mf)
        jac[:, 1, 3] = -MAX_DEPTH * sd
        # dg/dai = 2 on the search box [0.5, 0.995]; zero in the clipped stretches outside it.
        inside = (ai >= 0.5) & (ai < 0.5 + MAX_G / 2.0)
        jac[:, 2, 2] = np.where(inside, 2.0, 0.0)
        return jac

    def from_physical(self, q, mf=None) -> np.ndarray:
        """Canonical preimage: ad = sd = (tau_a + tau_s) / 6 and mf = tau_a / (tau_a + tau_s).

        With ``mf`` given, ad = tau_a / (6 mf) and sd = tau_s / (6 (1 - mf)) instead.
        Raises ValueError for leaves outside the image (tau_a + tau_s > 6, or
        ad or sd > 1 for the given mf).
        """
        tau_a, tau_s, g = _as_2d(q, 3).T
        total = tau_a + tau_s
        if mf is None:
            if (total > MAX_DEPTH * (1 + 1e-12)).any():
                raise ValueError(f"tau_a + tau_s = {total.max():.6g} > {MAX_DEPTH:g}: outside HyperBlend's reach")
            density = total / MAX_DEPTH
            mix = np.divide(tau_a, total, out=np.full_like(total, 0.5), where=total > 0)
            ad = sd = np.minimum(density, 1.0)
        else:
            mix = np.broadcast_to(np.asarray(mf, dtype=float), tau_a.shape)
            ad = np.divide(tau_a, MAX_DEPTH * mix, out=np.zeros_like(tau_a), where=mix > 0)
            sd = np.divide(tau_s, MAX_DEPTH * (1 - mix), out=np.zeros_like(tau_s), where=mix < 1)
            if (ad > 1 + 1e-12).any() or (sd > 1 + 1e-12).any():
                raise ValueError("no ad, sd in [0, 1] give these depths at this mix factor")
        ai = 0.5 + np.asarray(g) / 2.0
        return np.column_stack([ad, sd, ai, mix])


class PhysicalParameterisation(Parameterisation):
    """(sigma_a, sigma_s, g) of a leaf of thickness :data:`LEAF_THICKNESS`."""

    name = "physical"
    names = ("sigma_a", "sigma_s", "g")
    lower = np.array([0.0, 0.0, 0.0])
    upper = np.array([DENSITY_SCALE, DENSITY_SCALE, MAX_G])
    search_lower = lower
    search_upper = upper
    #: HyperBlend's fallback guess, mapped: tau_a = 0.47, tau_s = 1.86, g = 0.1.
    default_start = np.array([0.28 * 0.28 * DENSITY_SCALE, 0.72 * 0.43 * DENSITY_SCALE, 0.1])

    def physical(self, x) -> np.ndarray:
        x = _as_2d(x, 3)
        return np.column_stack([x[:, 0] * self.thickness, x[:, 1] * self.thickness, x[:, 2]])

    def physical_jacobian(self, x) -> np.ndarray:
        n = _as_2d(x, 3).shape[0]
        return np.broadcast_to(np.diag([self.thickness, self.thickness, 1.0]), (n, 3, 3)).copy()

    def from_physical(self, q) -> np.ndarray:
        q = _as_2d(q, 3)
        return np.column_stack([q[:, 0] / self.thickness, q[:, 1] / self.thickness, q[:, 2]])


HYPERBLEND = HyperBlendParameterisation()
PHYSICAL = PhysicalParameterisation()
PARAMETERISATIONS = {p.name: p for p in (HYPERBLEND, PHYSICAL)}


def parameterisation(name_or_object) -> Parameterisation:
    """The parameterisation called ``name`` ("hyperblend" or "physical"), or the object itself."""
    if isinstance(name_or_object, Parameterisation):
        return name_or_object
    try:
        return PARAMETERISATIONS[name_or_object]
    except KeyError:
        raise ValueError(f"unknown parameterisation {name_or_object!r}; expected one of {sorted(PARAMETERISATIONS)}") from None


def physical_to_leaf(q, thickness: float = LEAF_THICKNESS) -> LeafParams:
    """LeafParams of (N, 3) q = (tau_a, tau_s, g) at the given thickness."""
    q = _as_2d(q, 3)
    return LeafParams(q[:, 0] / thickness, q[:, 1] / thickness, q[:, 2], thickness)


def hyperblend_to_leaf(ad, sd, ai, mf) -> LeafParams:
    """HyperBlend 0.2's renderable slab: sigma_a = mf ad 3000, sigma_s = (1-mf) sd 3000, d = 0.002."""
    return HYPERBLEND.to_leaf(np.column_stack(np.broadcast_arrays(*map(np.asarray, (ad, sd, ai, mf)))))


def fibre(q, points: int = 11) -> np.ndarray:
    """(points, 4) HyperBlend parameters that all render as the one leaf q = (tau_a, tau_s, g).

    mf runs from tau_a/6 to 1 - tau_s/6; ad = tau_a/(6 mf), sd = tau_s/(6 (1-mf)).
    """
    tau_a, tau_s, g = np.asarray(q, dtype=float).reshape(3)
    lo, hi = tau_a / MAX_DEPTH, 1.0 - tau_s / MAX_DEPTH
    if lo > hi:
        raise ValueError(f"tau_a + tau_s = {tau_a + tau_s:g} > {MAX_DEPTH:g}: no HyperBlend point reaches it")
    mf = np.linspace(lo, hi, points)
    return HYPERBLEND.from_physical(np.tile([tau_a, tau_s, g], (points, 1)), mf=mf)


@dataclass(frozen=True)
class Degeneracy:
    """Rank of dq/dx at some points and the HyperBlend null direction there."""

    parameters: int  # n
    physical: int  # 3
    rank: np.ndarray  # (N,) numerical rank of dq/dx
    null_direction: np.ndarray  # (N, n) unit null vector of d(tau_a, tau_s)/d(ad, sd, mf), 0 for ai


def degeneracy(x, p: Parameterisation = HYPERBLEND) -> Degeneracy:
    """Rank of the map to physical quantities at (N, n) points x, with its null direction."""
    x = _as_2d(x, p.size)
    jac = p.physical_jacobian(x)
    rank = np.array([np.linalg.matrix_rank(j, tol=1e-9) for j in jac])
    null = np.zeros_like(x)
    if p is HYPERBLEND or isinstance(p, HyperBlendParameterisation):
        ad, sd, _, mf = x.T
        null = np.column_stack([-ad * (1 - mf), mf * sd, np.zeros_like(ad), mf * (1 - mf)])
        norm = np.linalg.norm(null, axis=1, keepdims=True)
        null = np.divide(null, norm, out=np.zeros_like(null), where=norm > 0)
    return Degeneracy(p.size, 3, rank, null)


def _as_2d(x, n: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x.reshape(1, -1) if x.size == n else x
    if x.ndim != 2 or x.shape[1] != n:
        raise ValueError(f"expected parameters of shape (N, {n}), got {np.shape(x)}")
    return x
