"""Specific absorption coefficients calibrated for the slab model on leaves of known biochemistry.

PROSPECT-D's coefficients K_i(lambda) (Féret et al. 2017) were calibrated inside
PROSPECT's plate model; the slab of :mod:`harness.model.biochemistry` divides the
same absorption differently among surface, scattering and absorption, so they do
not transfer (water and dry matter are retrieved worse than with PROSPECT-D
itself).  This module recalibrates them for the slab, the way the PROSPECT
coefficients were calibrated (Féret et al. 2008, 2017):

(a) *structure per leaf*: the concentrations are held at their measured values
    (anthocyanins and brown pigments, which ANGERS does not measure, at 0) and the
    structure is fitted: the scattering depth, its power-law exponent, g, the
    surface's cone half-angle and the two layers' shares of absorption and scattering,
    with the effects :data:`STRUCTURE_EFFECTS` (multiple scattering, integrating
    sphere, PROSPECT's plate interfaces with PROSPECT-D's refractive index, two
    layers).  The fit's residual at each wavelength is the part of
    (R - R_m, T - T_m) that no change of tau_a there can remove, to first order about
    tau_a = sum C K (:func:`projected_structure`, variable projection): the structure
    is set by how light splits between R and T, so an error of the K going in does not
    leak into it (a plain fit at tau_a = sum C K lets it; measured on synthetic leaves in
    tests/test_calibration_species.py).
    Why this model: every ANGERS leaf needs a surface (``results/loop-angers/``),
    g is free because the R/T split of a thin leaf in the near infrared depends on it,
    and the index is held at PROSPECT-D's so that the calibrated table keeps
    PROSPECT-D's refractive index.  The two layers are what the closed loop adds to
    220 of the 226 ANGERS leaves; without them the best any K can reach (the median
    RMSE of R and T with tau_a free per wavelength, 10 nm steps) is 0.0112, with
    them 0.0045, and the carotenoids of held-out leaves are overestimated by
    2.7 ug/cm2 on average (slope 1.5 against the measured; ``results/retrieval-species-cv/``
    before the layers).  The bandpass is left out: the leaves are from one instrument.
(b) *absorption per leaf and wavelength*: with that structure, the absorption
    depth tau_a,j(lambda) that best matches the measured R and T (least squares
    of the two) is found at every wavelength at once (:func:`invert_absorption`):
    R and T both fall monotonically with tau_a, so a grid in ln(tau_a) brackets
    the minimum and a vectorised golden-section search refines it, one slab-model
    call per step for the whole spectrum.  Each value gets a weight, the length
    of (dR/dtau_a, dT/dtau_a): where the leaf is opaque (tau_a barely changes R
    or T) it counts for little, as it would in a fit of R and T.
(c) *coefficients per wavelength*: the weighted non-negative least squares
    ``tau_a,j = sum_i C_ij K_i`` over the training leaves, for water and dry matter
    (:data:`CALIBRATED`), with the share of the measured pigments (chlorophyll a+b,
    carotenoids: :data:`MEASURED`) taken out at PROSPECT-D's K.  The pigments keep
    PROSPECT-D's K, and so do anthocyanins and brown pigments, which ANGERS does not
    measure.  Why not the pigments: chlorophyll and carotenoids covary with r = 0.95
    across the ANGERS leaves, so per wavelength the least squares cannot tell their K
    apart.  Calibrated with the other two, chlorophyll's K fell to 0 at 400-410 nm and to
    a third of PROSPECT-D's up to 480 nm, and the
    carotenoids of held-out species came out 2.8 ug/cm2 high (slope 0.98, RMSE 4.9
    against 2.2 with PROSPECT-D's pigment K; the two-layer slab, every second leaf
    of the five folds of :mod:`harness.loop.species_cv`).

(a)-(c) are iterated: the next structure fit uses the new K.  The refractive
index and the wavelength grid are those of the leaves (PROSPECT-D's index).

References
----------
J.-B. Féret, C. François, G. P. Asner, A. A. Gitelson, R. E. Martin, L. P. R. Bidel,
S. L. Ustin, G. le Maire, S. Jacquemoud (2008), PROSPECT-4 and 5: Advances in the leaf
optical properties model separating photosynthetic pigments, Remote Sens. Environ.
112, 3030-3043.

J.-B. Féret, A. A. Gitelson, S. D. Noble, S. Jacquemoud (2017), PROSPECT-D: Towards
modeling leaf optical properties through a complete lifecycle, Remote Sens. Environ.
193, 204-215.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping, Sequence

import numpy as np
from scipy.optimize import nnls

from harness.loop.closed_loop import FitResult, fit_leaf
from harness.loop.effects import simulate
from harness.model.biochemistry import FREE_G, SCALES, LeafBiochemistry
from harness.model.prospect_coefficients import (CONSTITUENTS, ProspectCoefficients, on_finer_grid,
                                                 read_prospect_d, read_slab_coefficients)
from harness.model.regions import domain_points
from harness.progress import NO_PROGRESS, Progress
from harness.render.backend import InProcessBackend
from harness.tools import rmse

__all__ = [
    "CALIBRATED",
    "MEASURED",
    "RETRIEVAL_FREE",
    "CalibratedRetrieval",
    "Calibration",
    "CalibrationIteration",
    "LeafAbsorption",
    "STRUCTURE_EFFECTS",
    "STRUCTURE_FREE",
    "SUBDOMAIN_FIELDS",
    "SUBDOMAIN_FREE",
    "TAU_RANGE",
    "TrainingLeaf",
    "calibrate",
    "coefficients_from_matrix",
    "fit_calibrated",
    "fit_coefficients",
    "invert_absorption",
    "leaf_absorption",
    "projected_structure",
    "retrieval_coefficients",
    "support",
]

#: The slab model of the calibration (and of the retrieval that uses its coefficients).
STRUCTURE_EFFECTS = ("multiple_scattering", "sphere_detection", "surface", "two_layer")
#: Structure fitted per training leaf; the effects' parameters are fitted as well (the surface's
#: cone half-angle, the layers' shares), the surface's index scale held at 1.
STRUCTURE_FREE = ("scattering", "scattering_exponent", "g")
#: Fitted in a retrieval with the calibrated coefficients (:func:`fit_calibrated`): every
#: concentration (anthocyanins and brown pigments too, as a PROSPECT-D inversion does),
#: scattering, exponent and g; the effects' parameters as well.
RETRIEVAL_FREE = FREE_G
#: Constituents whose concentrations a training leaf gives (ANGERS measures them).
MEASURED = ("chlorophyll", "carotenoids", "water", "dry_matter")
#: Constituents whose K is calibrated (module docstring, step (c)); the others keep PROSPECT-D's.
CALIBRATED = ("water", "dry_matter")
#: Taken from the 1700-2400 nm refit of :func:`fit_calibrated`.  Dry matter only: with this
#: slab, leave-species-out, LMA improved there (RMSE 2.74 -> 1.42 mg/cm2) and EWT did not
#: (1.81 -> 2.23; the slab's water uses the 970 and 1200 nm bands as well), so water stays
#: with the whole spectrum (``results/retrieval-species-cv/``; a choice made on those folds).
SUBDOMAIN_FIELDS = ("dry_matter",)
#: Fitted there: water, dry matter and the structure (the pigments absorb nothing there and stay).
SUBDOMAIN_FREE = tuple(f for f in RETRIEVAL_FREE if f in ("water", "dry_matter") or f in STRUCTURE_FREE)
#: Range searched for the absorption depth tau_a (unitless): below, the leaf is transparent to
#: far under the noise; above, opaque (the slab's albedo < 0.03 at the largest scattering depth).
TAU_RANGE = (1e-6, 500.0)
#: A constituent's K is calibrated where the starting table's exceeds this fraction of its maximum
#: (:func:`support`); elsewhere it keeps the starting value.
SUPPORT_FRACTION = 1e-3
_GRID_POINTS = 41
_GOLDEN_STEPS = 24  # bracket of 2 grid steps (0.65 in ln tau) -> 3e-6 in ln tau
_DERIVATIVE_STEP = 1e-3  # relative step of tau_a for the weights


@dataclass(frozen=True)
class TrainingLeaf:
    """A leaf with measured R, T (unitless, at ``wavelength_nm`` [nm]) and concentrations.

    ``concentrations``: the :data:`MEASURED` constituents in
    :data:`harness.model.prospect_coefficients.CONCENTRATION_UNITS`.
    """

    sample_id: str
    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    concentrations: Mapping[str, float]

    def __post_init__(self):
        missing = [c for c in MEASURED if self.concentrations.get(c) is None]
        if missing:
            raise ValueError(f"{self.sample_id}: no measured {', '.join(missing)}")
        n = np.asarray(self.wavelength_nm).size
        if np.asarray(self.reflectance).size != n or np.asarray(self.transmittance).size != n:
            raise ValueError(f"{self.sample_id}: R, T and wavelengths differ in length")
        object.__setattr__(self, "concentrations", {c: float(self.concentrations[c]) for c in MEASURED})

    def vector(self) -> np.ndarray:
        """The six concentrations in CONSTITUENTS order, anthocyanins and brown pigments 0."""
        return np.array([self.concentrations.get(c, 0.0) for c in CONSTITUENTS])

    def leaf(self, structure: LeafBiochemistry | None = None) -> LeafBiochemistry:
        """``structure`` (default :class:`LeafBiochemistry()`) with this leaf's concentrations."""
        base = structure or LeafBiochemistry()
        return base.replace(anthocyanins=0.0, brown=0.0, **self.concentrations)


@dataclass(frozen=True)
class LeafAbsorption:
    """Steps (a) and (b) for one leaf.

    ``structure``: the fitted leaf (measured concentrations, fitted structure);
    ``effect_params``: its surface.  ``structure_rmse``: RMSE of R and T (pooled) of that
    fit, tau_a = sum C K.  ``tau_a``: the absorption depth per wavelength (unitless);
    ``weight``: |(dR, dT)/dtau_a| there; ``inverted_rmse``: RMSE of R and T with
    ``tau_a`` (what any K can at best reach with this structure).  ``at_bound``: where
    tau_a is at an end of :data:`TAU_RANGE`.
    """

    sample_id: str
    structure: LeafBiochemistry
    effect_params: Mapping[str, float]
    structure_rmse: float
    tau_a: np.ndarray
    weight: np.ndarray
    inverted_rmse: float
    at_bound: np.ndarray
    seconds: float


def coefficients_from_matrix(wavelength_nm, refractive_index, matrix, source: str) -> ProspectCoefficients:
    """A :class:`ProspectCoefficients` from plain arrays (``matrix``: (n, 6), CONSTITUENTS order).

    Plain arrays cross process boundaries (a Dask task's arguments); the table's
    read-only mapping does not pickle.
    """
    m = np.asarray(matrix, dtype=float)
    frozen = [_frozen(np.asarray(wavelength_nm, dtype=float)), _frozen(np.asarray(refractive_index, dtype=float))]
    return ProspectCoefficients(*frozen, MappingProxyType({c: _frozen(m[:, k]) for k, c in enumerate(CONSTITUENTS)}),
                                source)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _absorber(table: ProspectCoefficients, tau_a: np.ndarray) -> ProspectCoefficients:
    """A table whose only absorber (the brown-pigment slot, at concentration 1) has depth ``tau_a``."""
    zero = np.zeros_like(table.wavelength_nm)
    m = np.column_stack([tau_a if c == "brown" else zero for c in CONSTITUENTS])
    return coefficients_from_matrix(table.wavelength_nm, table.refractive_index, m, "absorption depth")


def _absorber_leaf(structure: LeafBiochemistry) -> LeafBiochemistry:
    """``structure`` with one absorber at concentration 1 (the slot :func:`_absorber` fills)."""
    return structure.replace(chlorophyll=0.0, carotenoids=0.0, anthocyanins=0.0, brown=1.0, water=0.0,
                             dry_matter=0.0)


def invert_absorption(wavelength_nm, reflectance, transmittance, structure: LeafBiochemistry,
                      effect_params: Mapping[str, float], table: ProspectCoefficients,
                      effects: Sequence[str] = STRUCTURE_EFFECTS):
    """Step (b): per wavelength, the tau_a whose R and T come closest to the measured ones.

    Parameters
    ----------
    wavelength_nm, reflectance, transmittance : array_like
        The leaf (nm; unitless); where R or T is not finite, tau_a is NaN and its weight 0.
    structure : LeafBiochemistry
        Scattering, exponent, g and thickness (its concentrations are ignored).
    effect_params, effects
        The slab model (:func:`harness.loop.effects.simulate`).
    table : ProspectCoefficients
        At ``wavelength_nm``: its refractive index is the surface's.

    Returns
    -------
    tau_a, weight : ndarray
        The absorption depth (unitless, in :data:`TAU_RANGE`) and |(dR, dT)/dtau_a| there.
    model_r, model_t : ndarray
        R and T with that tau_a.
    """
    wl = np.asarray(wavelength_nm, dtype=float)
    r, t = np.asarray(reflectance, dtype=float), np.asarray(transmittance, dtype=float)
    measured = np.isfinite(r) & np.isfinite(t)
    r, t = np.where(measured, r, 0.0), np.where(measured, t, 0.0)
    absorber = _absorber_leaf(structure)

    def model(tau):
        sim = simulate(absorber, wl, effects, effect_params, coefficients=_absorber(table, tau))
        return sim.reflectance, sim.transmittance

    def cost(log_tau):
        mr, mt = model(np.exp(log_tau))
        return (mr - r) ** 2 + (mt - t) ** 2

    lo, hi = np.log(TAU_RANGE[0]), np.log(TAU_RANGE[1])
    grid = np.linspace(lo, hi, _GRID_POINTS)
    costs = np.array([cost(np.full(wl.shape, g)) for g in grid])  # (grid, wavelength)
    k = np.argmin(costs, axis=0)
    a = grid[np.maximum(k - 1, 0)]
    b = grid[np.minimum(k + 1, grid.size - 1)]
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = cost(c), cost(d)
    for _ in range(_GOLDEN_STEPS):
        left = fc < fd  # the minimum lies in [a, d]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        new_c, new_d = b - ratio * (b - a), a + ratio * (b - a)
        f_new = cost(np.where(left, new_c, new_d))
        fd, fc = np.where(left, fc, f_new), np.where(left, f_new, fd)
        c, d = np.where(left, new_c, d), np.where(left, c, new_d)
    log_tau = np.clip(0.5 * (a + b), lo, hi)
    best = costs[k, np.arange(wl.size)]
    log_tau = np.where(best < cost(log_tau), grid[k], log_tau)  # the bracket's end (a grid node) can be best
    tau = np.exp(log_tau)
    mr, mt = model(tau)
    step = _DERIVATIVE_STEP * tau
    ur, ut = model(tau + step)
    weight = np.where(measured, np.hypot(ur - mr, ut - mt) / step, 0.0)
    return np.where(measured, tau, np.nan), weight, mr, mt


def projected_structure(leaf: TrainingLeaf, table: ProspectCoefficients, start: LeafBiochemistry | None = None,
                        start_effects: Mapping[str, float] | None = None, max_nfev: int = 200,
                        effects: Sequence[str] = STRUCTURE_EFFECTS):
    """Step (a) with the absorption projected out: the structure that explains R and T up to a
    change of tau_a at each wavelength.

    At each wavelength the residual (R - R_m, T - T_m) of the leaf with tau_a = sum C K is
    replaced by its part orthogonal to (dR, dT)/dtau_a, i.e. what is left after the best
    first-order change of tau_a there (variable projection, linearised at sum C K).  The
    structure is then set by the split of light between R and T, not by how much is
    absorbed, so an error of K does not leak into it (with the plain residual it does: on
    synthetic leaves made with water K x 1.3 the alternation then converges slowly, see
    tests/test_calibration_species.py).

    Returns
    -------
    structure : LeafBiochemistry
        ``leaf``'s concentrations with the fitted scattering, exponent and g.
    effect_params : dict
        The parameters of ``effects``, fitted except :data:`harness.loop.effects.HELD_PARAMETERS`
        (``surface.n_scale`` 1: PROSPECT-D's index).
    rmse : float
        RMSE of R and T (pooled) of that structure with tau_a = sum C K (unprojected).
    """
    from scipy.optimize import least_squares

    from harness.loop.closed_loop import _Problem

    wl = np.asarray(leaf.wavelength_nm, dtype=float)
    r, t = np.asarray(leaf.reflectance, dtype=float), np.asarray(leaf.transmittance, dtype=float)
    use = np.isfinite(r) & np.isfinite(t)
    wl_u, r_u, t_u = wl[use], r[use], t[use]
    sub = table.at(wl_u)
    base = leaf.leaf(start)
    tau0 = sub.matrix() @ base.concentrations()
    step = _DERIVATIVE_STEP * np.maximum(tau0, TAU_RANGE[0])
    shifted = _absorber(sub, tau0 + step)
    # the structure and every effect parameter but the held ones, scaled and bounded as fit_leaf's
    problem = _Problem(effects, STRUCTURE_FREE, base, start_effects or {})

    def plain(x):
        structure, ep = problem.unpack(x)
        sim = simulate(structure, wl_u, effects, ep, coefficients=sub)
        return structure, ep, sim.reflectance - r_u, sim.transmittance - t_u

    def residuals(x):
        structure, ep, er, et = plain(x)
        up = simulate(_absorber_leaf(structure), wl_u, effects, ep, coefficients=shifted)
        dr, dt = up.reflectance - (er + r_u), up.transmittance - (et + t_u)
        norm = dr**2 + dt**2
        shift = -np.divide(er * dr + et * dt, norm, out=np.zeros_like(norm), where=norm > 1e-20)
        return np.concatenate([er + shift * dr, et + shift * dt])

    solution = least_squares(residuals, problem.x0, bounds=(problem.lower, problem.upper), method="trf",
                             diff_step=1e-4, max_nfev=max_nfev)
    structure, ep, er, et = plain(solution.x)
    return structure, ep, rmse(np.concatenate([er, et]))


def leaf_absorption(leaf: TrainingLeaf, refractive_index, matrix, start: LeafBiochemistry | None = None,
                    start_effects: Mapping[str, float] | None = None, max_nfev: int = 200,
                    projected: bool = True, effects: Sequence[str] = STRUCTURE_EFFECTS) -> LeafAbsorption:
    """Steps (a) and (b) for one leaf, with the coefficients ``matrix`` ((n, 6), CONSTITUENTS order,
    at the leaf's wavelengths) and ``refractive_index``; ``start``: the structure to start from.
    ``projected``: step (a) by :func:`projected_structure` (default), else a plain
    :func:`harness.loop.closed_loop.fit_leaf` of the structure with tau_a = sum C K."""
    t0 = time.perf_counter()
    wl = np.asarray(leaf.wavelength_nm, dtype=float)
    table = coefficients_from_matrix(wl, refractive_index, matrix, "calibration")
    if projected:
        structure, effect_params, structure_rmse = projected_structure(leaf, table, start, start_effects, max_nfev,
                                                                       effects)
    else:
        fit = fit_leaf(wl, leaf.reflectance, leaf.transmittance, effects, free=STRUCTURE_FREE,
                       start=leaf.leaf(start), effect_start=start_effects, coefficients=table, max_nfev=max_nfev)
        structure, effect_params, structure_rmse = fit.leaf, dict(fit.effect_params), rmse(fit.residuals)
    tau, weight, mr, mt = invert_absorption(wl, leaf.reflectance, leaf.transmittance, structure, effect_params,
                                            table, effects)
    with np.errstate(invalid="ignore"):
        bound = (tau <= TAU_RANGE[0] * (1 + 1e-6)) | (tau >= TAU_RANGE[1] * (1 - 1e-6))
    inverted = rmse(np.concatenate([mr - leaf.reflectance, mt - leaf.transmittance]))
    return LeafAbsorption(leaf.sample_id, structure, dict(effect_params), structure_rmse, tau, weight,
                          inverted, bound, time.perf_counter() - t0)


@dataclass(frozen=True)
class CalibratedRetrieval:
    """A leaf retrieved with the slab the coefficients are calibrated for (:func:`fit_calibrated`).

    ``whole``: the fit of the whole spectrum; ``subdomain``: the refit of
    :data:`SUBDOMAIN_FREE` on :data:`harness.model.regions.WATER_DRY_MATTER_DOMAIN_NM`
    (None where it was not asked for or the leaf has fewer than
    :data:`harness.model.regions.MIN_DOMAIN_WAVELENGTHS` wavelengths there).
    ``leaf``: the retrieved biochemistry, the pigments from ``whole`` and
    :data:`SUBDOMAIN_FIELDS` from ``subdomain`` where there is one.  ``rmse_r``, ``rmse_t``:
    the whole spectrum's fit (unitless).
    """

    whole: FitResult
    subdomain: FitResult | None

    @property
    def leaf(self) -> LeafBiochemistry:
        if self.subdomain is None:
            return self.whole.leaf
        return self.whole.leaf.replace(**{f: getattr(self.subdomain.leaf, f) for f in SUBDOMAIN_FIELDS})

    @property
    def rmse_r(self) -> float:
        return self.whole.rmse_r

    @property
    def rmse_t(self) -> float:
        return self.whole.rmse_t


@functools.lru_cache(maxsize=1)
def retrieval_coefficients() -> ProspectCoefficients:
    """The package's calibrated table on PROSPECT-D's 1 nm grid, what :func:`fit_calibrated` uses.

    The file has rows every 10 nm (the calibration's grid); its uncalibrated columns
    (the pigments, the refractive index) are PROSPECT-D's own at every nm, the calibrated
    ones (:data:`CALIBRATED`) interpolated between the rows
    (:func:`harness.model.prospect_coefficients.on_finer_grid`).  At 5 nm this retrieves
    chlorophyll with an RMSE of 3.9 ug/cm2 on 20 ANGERS leaves, against 4.6 with the pigments
    interpolated between the rows (README).
    """
    return on_finer_grid(read_slab_coefficients(), read_prospect_d())


def fit_calibrated(wavelength_nm, reflectance, transmittance, coefficients: ProspectCoefficients | None = None,
                   max_nfev: int = 400, subdomain: bool = True) -> CalibratedRetrieval:
    """Retrieve a leaf with the slab the coefficients are calibrated for.

    :func:`harness.loop.closed_loop.fit_leaf` of :data:`STRUCTURE_EFFECTS` with every
    concentration, the structure, g and the effects' parameters free (:data:`RETRIEVAL_FREE`)
    on the whole spectrum; then, with ``subdomain``, a refit on 1700-2400 nm alone
    (:data:`harness.model.regions.WATER_DRY_MATTER_DOMAIN_NM`, Féret et al. 2019) of water,
    dry matter, the structure and the effects' parameters from it (:data:`SUBDOMAIN_FREE`), the
    pigments held, which gives the retrieved dry matter (:data:`SUBDOMAIN_FIELDS`).

    Parameters
    ----------
    wavelength_nm, reflectance, transmittance : array_like
        The leaf (nm; unitless).
    coefficients : ProspectCoefficients, optional
        Default: the package's calibrated table on the 1 nm grid (:func:`retrieval_coefficients`).
    max_nfev : int
        scipy ``least_squares``' ``max_nfev`` of each fit.
    subdomain : bool
        Take dry matter from the refit on 1700-2400 nm.

    Returns
    -------
    CalibratedRetrieval

    References
    ----------
    J.-B. Féret et al. (2019), Estimating leaf mass per area and equivalent water thickness
    based on leaf optical properties: Potential and limitations of physical modeling and
    machine learning, Remote Sens. Environ. 231, 110959.
    """
    table = coefficients or retrieval_coefficients()
    whole = fit_leaf(wavelength_nm, reflectance, transmittance, STRUCTURE_EFFECTS, free=RETRIEVAL_FREE,
                     coefficients=table, max_nfev=max_nfev)
    if not subdomain:
        return CalibratedRetrieval(whole, None)
    inside = domain_points(wavelength_nm, reflectance, transmittance)
    if inside is None:
        return CalibratedRetrieval(whole, None)
    refit = fit_leaf(wavelength_nm, reflectance, transmittance, STRUCTURE_EFFECTS, free=SUBDOMAIN_FREE,
                     start=whole.leaf, effect_start=whole.effect_params, mask=inside, coefficients=table,
                     max_nfev=max_nfev)
    return CalibratedRetrieval(whole, refit)


def support(table: ProspectCoefficients, names: Sequence[str] = MEASURED,
            fraction: float = SUPPORT_FRACTION) -> np.ndarray:
    """(wavelengths, len(names)) mask: where each constituent's K in ``table`` exceeds ``fraction``
    of its largest value (chlorophyll to 766 nm, carotenoids to 558 nm, water from 932 nm and
    dry matter everywhere for PROSPECT-D's table at 1e-3)."""
    return np.column_stack([table.specific[n] > fraction * table.specific[n].max() for n in names])


def fit_coefficients(concentrations: np.ndarray, tau_a: np.ndarray, weight: np.ndarray,
                     names: Sequence[str] = MEASURED, mask: np.ndarray | None = None,
                     fixed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Step (c): per wavelength, weighted NNLS of ``tau_a[j] = sum_i C[j, i] K_i``.

    Parameters
    ----------
    concentrations : ndarray, shape (leaves, len(names))
        Measured concentrations (units of CONCENTRATION_UNITS).
    tau_a, weight : ndarray, shape (leaves, wavelengths)
        Absorption depths and their weights (:func:`invert_absorption`).
    names : sequence of str
        The constituents, for the column scaling (:data:`harness.model.biochemistry.SCALES`).
    mask : ndarray of bool, shape (wavelengths, len(names)), optional
        Where each K is fitted (default everywhere; :func:`support`).  Elsewhere K is
        ``fixed`` and its share ``C K`` is taken out of tau_a first: a pigment cannot
        take over water's absorption in the infrared because the two covary across leaves.
    fixed : ndarray, shape (wavelengths, len(names)), optional
        K outside ``mask`` (default 0).

    Returns
    -------
    K : ndarray, shape (wavelengths, len(names))
        Non-negative specific absorption coefficients (COEFFICIENT_UNITS).
    misfit : ndarray, shape (wavelengths,)
        Weighted RMS of tau_a - C K over the leaves, divided by the weighted RMS of tau_a
        (0: the linear mixing model holds exactly).
    """
    c = np.asarray(concentrations, dtype=float)
    w = np.asarray(weight, dtype=float)
    tau = np.where(w > 0, np.asarray(tau_a, dtype=float), 0.0)  # unmeasured points (NaN) have weight 0
    n_wl = tau.shape[1]
    mask = np.ones((n_wl, c.shape[1]), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    fixed = np.zeros((n_wl, c.shape[1])) if fixed is None else np.asarray(fixed, dtype=float)
    scale = np.array([SCALES[n] for n in names])  # columns of similar size: better conditioned NNLS
    k = np.where(mask, 0.0, fixed)
    misfit = np.zeros(n_wl)
    for j in range(n_wl):
        wj, free = w[:, j], mask[j]
        rest = tau[:, j] - c[:, ~free] @ fixed[j, ~free]
        a = (c[:, free] / scale[free]) * wj[:, None]
        b = rest * wj
        x = nnls(a, b, maxiter=50 * c.shape[1])[0] if free.any() else np.zeros(0)
        k[j, free] = x / scale[free]
        norm = float(np.sqrt(np.sum((tau[:, j] * wj) ** 2)))
        misfit[j] = float(np.sqrt(np.sum((a @ x - b) ** 2))) / norm if norm > 0 else 0.0
    return k, misfit


@dataclass(frozen=True)
class CalibrationIteration:
    """One pass of (a)-(c) over the training leaves.

    ``structure_rmse``: median over leaves of the structure fit's RMSE of R and T (the K
    going in); ``inverted_rmse``: median with the per-wavelength tau_a (the best any K can do
    with those structures); ``misfit``: median over wavelengths of step (c)'s relative misfit;
    ``change``: median over the calibrated (wavelength, constituent) entries of
    |K_new - K_old| / (K_old + 1e-3 max K_old).
    """

    iteration: int
    structure_rmse: float
    inverted_rmse: float
    misfit: float
    change: float
    seconds: float


@dataclass(frozen=True)
class Calibration:
    """The calibrated table and how it was reached.

    ``coefficients``: on the leaves' wavelengths, PROSPECT-D's refractive index, the
    :data:`CALIBRATED` constituents' K recalibrated and the others PROSPECT-D's.
    ``training``: the training leaves' ids; ``iterations``: one record per pass;
    ``leaves``: the last pass's steps (a)-(b) per leaf; ``misfit``: step (c)'s relative
    misfit per wavelength of the last pass.
    """

    coefficients: ProspectCoefficients
    training: tuple[str, ...]
    iterations: tuple[CalibrationIteration, ...]
    leaves: tuple[LeafAbsorption, ...]
    misfit: np.ndarray
    seconds: float


def _common_grid(leaves: Sequence[TrainingLeaf]) -> np.ndarray:
    if not leaves:
        raise ValueError("no training leaves")
    wl = np.asarray(leaves[0].wavelength_nm, dtype=float)
    for leaf in leaves[1:]:
        if not np.array_equal(np.asarray(leaf.wavelength_nm, dtype=float), wl):
            raise ValueError(f"{leaf.sample_id}: wavelengths differ from {leaves[0].sample_id}'s; "
                             "resample the leaves to one grid")
    return wl


def calibrate(leaves: Sequence[TrainingLeaf], *, iterations: int = 2, base: ProspectCoefficients | None = None,
              first_pass: Mapping[str, LeafAbsorption] | None = None, backend=None,
              progress: Progress = NO_PROGRESS) -> Calibration:
    """Recalibrate K for the slab model on ``leaves`` (module docstring).

    Parameters
    ----------
    leaves : sequence of TrainingLeaf
        On one wavelength grid, finite R and T.
    iterations : int
        Passes of (a)-(c); the first starts from ``base``.
    base : ProspectCoefficients, optional
        The starting table (default PROSPECT-D's), read at the leaves' wavelengths.
    first_pass : mapping of str to LeafAbsorption, optional
        Steps (a)-(b) of the first pass already made with ``base`` (by sample id): they
        depend only on the leaf and ``base``, so folds that share leaves share them.
    backend : harness.render.backend.Backend, optional
        Runs the per-leaf steps (default: in this process, one after the other).
    progress : Progress
        Counts the leaves of each pass.

    Returns
    -------
    Calibration
    """
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    t_start = time.perf_counter()
    wl = _common_grid(leaves)
    table = (base or read_prospect_d()).at(wl)
    matrix = table.matrix().copy()
    cols = [CONSTITUENTS.index(c) for c in MEASURED]
    conc = np.array([[leaf.concentrations[c] for c in MEASURED] for leaf in leaves])
    fitted = support(base or read_prospect_d()).astype(float)
    fitted = np.column_stack([np.interp(wl, (base or read_prospect_d()).wavelength_nm, m) > 0.5 for m in fitted.T])
    fitted &= np.isin(MEASURED, CALIBRATED)  # the pigments' K stay the starting table's (step (c))
    held = table.matrix()[:, cols]
    records, absorption, misfit = [], [], np.zeros(wl.size)
    previous: dict[str, LeafAbsorption] = {}
    for it in range(iterations):
        t0 = time.perf_counter()
        reuse = first_pass if it == 0 and first_pass else {}
        todo = [leaf for leaf in leaves if leaf.sample_id not in reuse]
        task = functools.partial(_leaf_task, refractive_index=np.asarray(table.refractive_index),
                                 matrix=np.asarray(matrix), previous=previous)
        done = _map(backend, task, todo, progress, f"calibration pass {it + 1}")
        by_id = {**{k: v for k, v in reuse.items()}, **{a.sample_id: a for a in done}}
        absorption = [by_id[leaf.sample_id] for leaf in leaves]
        k_new, misfit = fit_coefficients(conc, np.array([a.tau_a for a in absorption]),
                                         np.array([a.weight for a in absorption]), mask=fitted, fixed=held)
        old = matrix[:, cols]
        rel = np.abs(k_new - old) / (np.abs(old) + 1e-3 * np.abs(old).max(axis=0) + 1e-300)
        change = float(np.median(rel[fitted])) if fitted.any() else 0.0
        matrix = matrix.copy()
        matrix[:, cols] = k_new
        records.append(CalibrationIteration(it + 1, float(np.median([a.structure_rmse for a in absorption])),
                                            float(np.median([a.inverted_rmse for a in absorption])),
                                            float(np.median(misfit)), change, time.perf_counter() - t0))
        previous = {a.sample_id: a for a in absorption}
    source = (f"slab-model calibration on {len(leaves)} leaves, {iterations} passes "
              f"(harness.loop.calibration), from {table.source}")
    coefficients = coefficients_from_matrix(wl, table.refractive_index, matrix, source)
    return Calibration(coefficients, tuple(leaf.sample_id for leaf in leaves), tuple(records), tuple(absorption),
                       misfit, time.perf_counter() - t_start)


def _leaf_task(leaf: TrainingLeaf, refractive_index, matrix, previous) -> LeafAbsorption:
    """(a)-(b) of one leaf, started from its structure of the previous pass when there is one."""
    before = previous.get(leaf.sample_id)
    return leaf_absorption(leaf, refractive_index, matrix, start=before.structure if before else None,
                           start_effects=before.effect_params if before else None)


def _map(backend, fn, items, progress: Progress, label: str) -> list:
    """``fn`` over ``items`` on ``backend`` (default: this process, one after the other)."""
    if not items:
        return []
    progress.start(len(items), label)
    try:
        if backend is None:
            with InProcessBackend(1, serve=False) as serial:
                return serial.map(fn, list(items), labels=[i.sample_id for i in items], progress=progress)
        return backend.map(fn, list(items), labels=[i.sample_id for i in items], progress=progress)
    finally:
        progress.close()
