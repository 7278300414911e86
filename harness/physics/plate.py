"""Plate optics: dielectric interfaces and stacked slabs combined by flux adding.

A leaf's scattering body (one or two index-matched slabs, :class:`SlabOptics`)
gets dielectric faces of refractive index n (PROSPECT-D's n(lambda)) by the
plate model of Allen et al. (1969), itself Stokes' (1862) summation of the
interreflections between the faces of a plate, as PROSPECT uses it (Jacquemoud
and Baret 1990).  The incident beam crosses the top face with the transmissivity
``t_av(alpha, n)`` averaged over a solid angle of half-width alpha (Stern 1964;
Allen 1973; PROSPECT's alpha = 40 deg mimics the roughness of the leaf surface);
light inside meets the faces as diffuse light.  Two slabs are stacked the same
way (:func:`add_layers`), with the light between them treated as diffuse (the
two-stream assumption).  All fluxes are unitless fractions of the incident flux.

References
----------
G. G. Stokes (1862), "On the intensity of the light reflected from or
transmitted through a pile of plates", Proc. R. Soc. Lond. 11, 545-556.
F. Stern (1964), "Transmission of isotropic radiation across an interface
between two dielectrics", Appl. Opt. 3, 111-113.
W. A. Allen, H. W. Gausman, A. J. Richardson and J. R. Thomas (1969),
"Interaction of isotropic light with a compact plant leaf", J. Opt. Soc. Am. 59,
1376-1379.
W. A. Allen (1973), "Transmission of isotropic light across a dielectric surface
in two and three dimensions", J. Opt. Soc. Am. 63, 664-666.
S. Jacquemoud and F. Baret (1990), "PROSPECT: a model of leaf optical properties
spectra", Remote Sens. Environ. 34, 75-91.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from harness.model.result import SlabOptics

__all__ = ["Body", "add_interfaces", "add_layers", "average_transmissivity", "diffuse_face_transmissivities",
           "normal_fresnel_reflectance"]


@dataclass(frozen=True)
class Body:
    """Fluxes of a (possibly asymmetric) stack of slabs, unitless arrays.

    Attributes
    ----------
    r : ndarray
        Reflectance for a normal beam from above.
    t_diffuse, t_direct : ndarray
        That beam's transmitted diffuse and unscattered parts.
    rd_top, rd_bottom : ndarray
        Reflectance for diffuse incidence from above / from below.
    td : ndarray
        Diffuse transmittance (the same both ways, by reciprocity).
    """

    r: np.ndarray
    t_diffuse: np.ndarray
    t_direct: np.ndarray
    rd_top: np.ndarray
    rd_bottom: np.ndarray
    td: np.ndarray

    @classmethod
    def from_slab(cls, optics: SlabOptics) -> "Body":
        """The body of one symmetric slab."""
        return cls(optics.reflectance, optics.diffuse_part_of_transmittance, optics.unscattered_transmittance,
                   optics.diffuse_reflectance, optics.diffuse_reflectance, optics.diffuse_transmittance)


def add_layers(top: Body, bottom: Body) -> Body:
    """``top`` over ``bottom`` by flux adding, with diffuse light between them.

    The direct beam leaving ``top`` meets ``bottom`` as a normal beam, the rest as
    diffuse light; the interreflections sum to ``1 / (1 - rd_bottom(top) rd_top(bottom))``.

    Parameters
    ----------
    top, bottom : Body
        The two stacks, arrays of one shape (unitless).

    Returns
    -------
    Body
        The combined stack (unitless).

    References
    ----------
    Stokes (1862).
    """
    k = 1.0 / (1.0 - top.rd_bottom * bottom.rd_top)
    up = top.t_diffuse * bottom.rd_top + top.t_direct * bottom.r  # reflected by the lower layer
    r = top.r + top.td * up * k
    t_direct = top.t_direct * bottom.t_direct
    t_total = (top.t_diffuse * bottom.td + top.t_direct * (bottom.t_diffuse + bottom.t_direct)
               + up * top.rd_bottom * bottom.td * k)
    rd_top = top.rd_top + top.td * bottom.rd_top * top.td * k
    rd_bottom = bottom.rd_bottom + bottom.td * top.rd_bottom * bottom.td * k
    td = top.td * bottom.td * k
    return Body(r, t_total - t_direct, t_direct, rd_top, rd_bottom, td)


def normal_fresnel_reflectance(n) -> np.ndarray:
    """Fresnel reflectance at normal incidence, ((n - 1) / (n + 1))**2 (unitless).

    References
    ----------
    M. Born and E. Wolf, Principles of Optics, 7th ed., Cambridge 1999, section 1.5.
    """
    n = np.asarray(n, dtype=float)
    return ((n - 1.0) / (n + 1.0)) ** 2


def average_transmissivity(alpha_deg: float, n) -> np.ndarray:
    """Transmissivity air -> n of a dielectric interface averaged over a cone.

    Stern's (1964) closed form of the Fresnel transmissivity integrated over a
    cone, in the arrangement of PROSPECT's ``tav`` (Jacquemoud and Baret 1990):
    the same operations in the same order as prosail's ``prospect_d.calctav``, so
    the values are the same to the last bit (``tests/test_plate.py`` checks it).

    Parameters
    ----------
    alpha_deg : float
        Half-width of the cone of incidence around the normal, degrees, in
        (0, 90]; 90 is isotropic (diffuse) light.
    n : array_like
        Refractive index of the denser medium (> 1), unitless.

    Returns
    -------
    ndarray
        The Fresnel transmissivity (unpolarised) averaged over incidence within
        ``alpha_deg`` with the weight ``cos(theta) sin(theta)``, unitless.

    Raises
    ------
    ValueError
        If ``alpha_deg`` is outside (0, 90].

    References
    ----------
    F. Stern (1964), Appl. Opt. 3, 111-113; W. A. Allen (1973), J. Opt. Soc. Am.
    63, 664-666; S. Jacquemoud and F. Baret (1990), Remote Sens. Environ. 34, 75-91.
    """
    if not 0.0 < alpha_deg <= 90.0:
        raise ValueError(f"alpha_deg must lie in (0, 90], got {alpha_deg!r}")
    n = np.asarray(n, dtype=float)
    return _transmissivity(float(alpha_deg), np.ascontiguousarray(n).tobytes()).reshape(n.shape)


@functools.lru_cache(maxsize=64)
def _transmissivity(alpha_deg: float, n_bytes: bytes) -> np.ndarray:
    """:func:`average_transmissivity` of the float64 indices in ``n_bytes`` (read-only): a fit's
    Jacobian perturbs one parameter at a time, so most calls repeat the indices of the last."""
    i = _index_terms(n_bytes)
    sa = np.sin(np.deg2rad(alpha_deg))
    b2 = sa * sa - i.npx / 2
    b1 = np.sqrt(b2 * b2 + i.k) if alpha_deg != 90 else 0.0
    b = b1 - b2
    ts = (i.k2 / (6 * b**3) + i.k / b - b / 2) - i.ts_at_a
    den_b = i.two_npx * b - i.nm2
    tp = (i.minus_2n2 * (b - i.a) / i.npx2 + i.tp2_factor * np.log(b / i.a) / i.nm2
          + i.n2 * (1 / b - i.inverse_a) / 2
          + i.tp4_factor * np.log(den_b / i.den_a) / (i.npx3 * i.nm2)
          + i.tp5_factor * (1.0 / den_b - i.inverse_den_a) / i.npx3)
    out = (ts + tp) / (2 * sa**2)
    out.flags.writeable = False
    return out


class _IndexTerms(NamedTuple):
    n2: np.ndarray
    npx: np.ndarray
    nm2: np.ndarray
    a: np.ndarray
    k: np.ndarray
    k2: np.ndarray
    ts_at_a: np.ndarray
    two_npx: np.ndarray
    minus_2n2: np.ndarray
    tp2_factor: np.ndarray
    den_a: np.ndarray
    inverse_den_a: np.ndarray
    inverse_a: np.ndarray
    tp4_factor: np.ndarray
    tp5_factor: np.ndarray
    npx2: np.ndarray
    npx3: np.ndarray


@functools.lru_cache(maxsize=64)
def _index_terms(n_bytes: bytes) -> _IndexTerms:
    """The terms of :func:`_transmissivity` that depend on the index alone, computed once for
    the cone's and the diffuse transmissivity of one index (Stern's a, k, and the b = a end of
    the integral)."""
    nr = np.frombuffer(n_bytes)
    n2 = nr * nr
    npx = n2 + 1
    nm = n2 - 1
    nm2 = nm**2
    a = (nr + 1) * (nr + 1) / 2.0
    k = -nm * nm / 4.0
    k2 = k**2
    two_npx = 2 * npx
    minus_2n2 = -2 * n2
    den_a = two_npx * a - nm2
    n4 = n2**2
    return _IndexTerms(n2=n2, npx=npx, nm2=nm2, a=a, k=k, k2=k2, ts_at_a=k2 / (6 * a**3) + k / a - a / 2,
                       two_npx=two_npx, minus_2n2=minus_2n2, tp2_factor=minus_2n2 * npx, den_a=den_a,
                       inverse_den_a=1 / den_a, inverse_a=1 / a, tp4_factor=16 * n4 * (n4 + 1),
                       tp5_factor=16 * n2**3, npx2=npx**2, npx3=npx**3)


def diffuse_face_transmissivities(n) -> tuple[np.ndarray, np.ndarray]:
    """Transmissivities of a face of index ``n`` for isotropic light: air -> n, and n -> air
    (``t_av(90, n) / n**2``, by reciprocity), unitless.

    References
    ----------
    Stern (1964); Allen et al. (1969).
    """
    n = np.asarray(n, dtype=float)
    inward = average_transmissivity(90.0, n)
    return inward, inward / n**2


def add_interfaces(body: Body, n, alpha_deg: float = 40.0):
    """``body`` between two dielectric faces of index n: the leaf's R and T.

    The plate model with a scattering body in place of PROSPECT's absorbing plate:

    * top face, from outside: transmits ``t_alpha = t_av(alpha, n)`` of the beam,
      reflects the rest; from inside (diffuse light): ``t21 = t_av(90, n) / n**2``,
      ``r21 = 1 - t21``.
    * bottom face from inside: the same ``r21``, ``t21`` for diffuse light; the
      unscattered beam meets it at normal incidence, ``r0 = ((n - 1)/(n + 1))**2``.
    * body + bottom face first (B), then the top face over B; light reflected
      between the faces and the body is treated as diffuse.

    Parameters
    ----------
    body : Body
        The scattering body (unitless arrays).
    n : array_like
        Refractive index of the faces, per entry of ``body`` (unitless).
    alpha_deg : float
        Half-width of the cone of incidence, degrees (:func:`average_transmissivity`).

    Returns
    -------
    reflectance, transmittance, unscattered : ndarray
        Unitless.  ``unscattered`` is the part of ``transmittance`` that was
        neither scattered nor reflected (what an integrating sphere adds to the
        diffuse part).

    References
    ----------
    Allen et al. (1969); Stokes (1862); Jacquemoud and Baret (1990).
    """
    n = np.asarray(n, dtype=float)
    t_alpha = average_transmissivity(alpha_deg, n)
    _, t21 = diffuse_face_transmissivities(n)
    r21 = 1.0 - t21
    r0 = normal_fresnel_reflectance(n)
    kb = 1.0 / (1.0 - body.rd_bottom * r21)
    back = r21 * body.t_diffuse + r0 * body.t_direct  # reflected up by the bottom face
    t_b = t21 * body.t_diffuse + (1.0 - r0) * body.t_direct + back * body.rd_bottom * t21 * kb
    r_b = body.r + back * body.td * kb
    rd_b = body.rd_top + body.td * r21 * body.td * kb
    td_b = body.td * t21 * kb
    kt = 1.0 / (1.0 - r21 * rd_b)
    reflectance = (1.0 - t_alpha) + t_alpha * r_b * t21 * kt
    transmittance = t_alpha * t_b + t_alpha * r_b * r21 * td_b * kt
    unscattered = t_alpha * (1.0 - r0) * body.t_direct
    return reflectance, transmittance, unscattered
