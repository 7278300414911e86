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

    PROSPECT's ``tav``, computed by prosail's own ``prospect_d.calctav``.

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
    Stern (1964); Allen (1973); Jacquemoud and Baret (1990).
    """
    if not 0.0 < alpha_deg <= 90.0:
        raise ValueError(f"alpha_deg must lie in (0, 90], got {alpha_deg!r}")
    n = np.asarray(n, dtype=float)
    return _transmissivity(float(alpha_deg), np.ascontiguousarray(n).tobytes()).reshape(n.shape)


@functools.lru_cache(maxsize=64)
def _transmissivity(alpha_deg: float, n_bytes: bytes) -> np.ndarray:
    """:func:`average_transmissivity` of the float64 indices in ``n_bytes`` (read-only): a fit's
    Jacobian perturbs one parameter at a time, so most calls repeat the indices of the last."""
    # imported here: the prosail package imports its SAIL model (and numba) with it, 0.5 s
    from prosail.prospect_d import calctav

    out = np.array(calctav(alpha_deg, np.frombuffer(n_bytes)), dtype=float)
    out.flags.writeable = False
    return out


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
