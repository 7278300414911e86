"""Closing the loop with measured spectra: fit, diagnose, add effects, repeat, judge.

1. :func:`fit_leaf` -- least squares of a spectrally constrained leaf
   (:mod:`harness.model.biochemistry`: six PROSPECT-D concentrations, a scattering
   depth with an optional power law, g fixed or fitted, fixed thickness) with a chosen set of
   effects (:mod:`harness.loop.effects`) to one leaf's R and T at all wavelengths at
   once.  The multiple-scattering slab engine is pluggable (``engine=``, kept in
   each :class:`FitResult`): POV-Ray's rendered slab table
   (:class:`harness.render.slab_table.RenderedSlabTable`, what ``python -m harness loop``
   uses by default) or the tabulated adding-doubling
   (:class:`harness.physics.slab_table.AddingDoublingTable`; the default here, with
   ``engine=None``, is such tables at the g nodes interpolated in g,
   :mod:`harness.physics.asymmetry_interpolation`), each about a millisecond per spectrum;
   :func:`verify_fit` evaluates a fitted leaf again with any other engine -- the
   exact adding-doubling solver, or POV-Ray renders per slab
   (:class:`harness.render.slab_table.PovraySlabModel`, 0.5-3 s a slab: a few wavelengths).
2. :func:`diagnose` -- where the residuals are (spectral regions, R vs T, sum vs
   difference) and how much of them each effect's signature explains (the
   residual projected on the Jacobian columns of the effect's parameters, or on
   the change the effect makes when it has none).
3. :func:`score_candidate` -- BIC and blocked cross-validation of a model with one
   more effect.  Spectral residuals are correlated, so the BIC uses an effective
   number of points (:func:`effective_points`): by default ``n (1 - rho) / (1 + rho)``
   from the lag-1 autocorrelation ``rho`` of the candidate's residuals (the larger
   model's, as an F-test takes the error variance from the full model), or, with
   ``correlation_length_nm``, one point per that many nm of R and T, which does
   not change with the sampling step.  Blocked CV: the wavelengths are cut into
   contiguous 25 nm blocks dealt to ``cv_blocks`` folds; each fold in turn is
   left out of the fit and predicted (:func:`cv_folds`).
4. :func:`closed_loop` -- start from a base model; stop when its fit is explained
   within the measurement noise (:mod:`harness.loop.verdict`); else score every
   candidate effect and accept the best when it lowers the BIC by more than
   ``bic_threshold`` *and* lowers the CV error by more than ``cv_min_gain``
   (relative); stop when none does.  The final fit gets a verdict.

Nothing here reads or writes files; the results are typed dataclasses.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares

from harness.model.biochemistry import BOUNDS, DEFAULT_FREE, FREE_G, SCALES, LeafBiochemistry
from harness.model.prospect_coefficients import ProspectCoefficients
from harness.model.regions import region_masks
from harness.tools import rmse
from harness.loop.effects import (EFFECTS, HELD_PARAMETERS, compatible, effect_parameters, fitted_fields, run_chain,
                                  simulate)
from harness.loop.jacobian import chain_jacobian, chain_runs
from harness.loop.noise import NoiseEstimate, estimate_noise
from harness.loop.verdict import VERDICT_RATIO, Verdict, judge

__all__ = [
    "ADAPTIVE_FREE",
    "ALTERNATIVE_STRUCTURES",
    "CANDIDATE_EFFECTS",
    "CORRELATION_LENGTH_NM",
    "CandidateScore",
    "Diagnosis",
    "FitResult",
    "LoopResult",
    "LoopStep",
    "STRUCTURE_RATIO",
    "Verification",
    "blocked_cv_rmse",
    "closed_loop",
    "cv_folds",
    "diagnose",
    "effective_points",
    "fit_leaf",
    "lag1_autocorrelation",
    "retrieval_summary",
    "score_candidate",
    "verify_fit",
    "with_cv",
]

#: What the adaptive model fits: the biochemistry, g, and the surface's refractive-index scale.
ADAPTIVE_FREE = FREE_G + ("surface.n_scale",)
#: Relative step of the fits' forward differences, in the scaled variables (scipy's ``diff_step``).
DIFF_STEP = 1e-4
#: Noise ratio above which the adaptive model also tries the alternative structures
#: (:data:`ALTERNATIVE_STRUCTURES`) beside the slab's effects (unitless).  A fit by the right
#: model leaves white noise: ratio sqrt(1 - p / n), 0.96-1.03 on the free-g model's 14
#: iadpython nulls (results/loop-generalisation, 5 nm, 822 points), whose standard deviation
#: is about 1 / sqrt(2 n) = 0.025; 1.1 is four of those above 1.  Not a stop: the adaptive
#: model's search for effects goes on while a candidate passes the BIC and CV tests, since a
#: bandpass on a smooth spectrum can leave as little as 1.03 x the noise.
STRUCTURE_RATIO = 1.1
#: Candidates that replace the slab's structure (they exclude its surface and layers): each is
#: given a selection of its own beside the slab's (:func:`closed_loop`).
ALTERNATIVE_STRUCTURES = ("plate_stack",)
#: Effects the loop may add, in the order they are tried.
CANDIDATE_EFFECTS = ("multiple_scattering", "sphere_detection", "surface", "bandpass", "two_layer",
                     "dielectric_faces", "plate_stack")


@dataclass(frozen=True)
class FitResult:
    """One fitted leaf.

    ``leaf``: fitted biochemistry.  ``effect_params``: ``{"effect.parameter": value}``.
    ``model_r``, ``model_t``: the model at ``wavelength_nm``; ``residual_r``,
    ``residual_t``: model minus measurement (NaN where the measurement is, or
    where the point was left out).  ``rmse_r``, ``rmse_t``: over the points fitted.
    ``rss``: sum of squared residuals; ``n_points``: residuals fitted (R and T);
    ``n_params``: free parameters.  ``seconds``: wall time; ``evaluations``: model runs (the residual's, and the
    Jacobians' whole or partial reruns of the chain).
    """

    effects: tuple[str, ...]
    leaf: LeafBiochemistry
    effect_params: Mapping[str, float]
    free: tuple[str, ...]
    wavelength_nm: np.ndarray
    model_r: np.ndarray
    model_t: np.ndarray
    residual_r: np.ndarray
    residual_t: np.ndarray
    rmse_r: float
    rmse_t: float
    rss: float
    n_points: int
    n_params: int
    seconds: float
    evaluations: int
    success: bool
    message: str
    engine: object = None  # the multiple-scattering slab engine used (None: the default)

    @property
    def residuals(self) -> np.ndarray:
        """R residuals then T residuals over the fitted points."""
        r, t = self.residual_r, self.residual_t
        return np.concatenate([r[np.isfinite(r)], t[np.isfinite(t)]])

    def bic(self, n_effective: float | None = None) -> float:
        """n ln(RSS / n) + k ln n with n = ``n_effective`` (default: all points)."""
        n = float(self.n_points if n_effective is None else n_effective)
        return n * np.log(self.rss / self.n_points) + self.n_params * np.log(n)


class _Problem:
    """Maps the scaled variable vector to a leaf and effect parameters.

    ``free`` names the biochemistry fields fitted and any of the effects'
    :data:`harness.loop.effects.HELD_PARAMETERS` to fit as well; every other
    parameter of a switched-on effect is fitted, and held ones stay at their start.
    """

    def __init__(self, effects, free, start: LeafBiochemistry, effect_start: Mapping[str, float]):
        self.effects = tuple(effects)
        self.free = fitted_fields((f for f in free if "." not in f), self.effects)
        self.start = start
        self.effect_start = dict(effect_parameters(self.effects))
        self.effect_start.update(effect_start)
        self.effect_names = tuple(k for k in self.effect_start if k not in HELD_PARAMETERS or k in free)
        names, lo, hi, scale, x0 = [], [], [], [], []
        for name in self.free:
            b = BOUNDS[name]
            names.append(name), lo.append(b[0]), hi.append(b[1]), scale.append(SCALES[name])
            x0.append(getattr(start, name))
        for key in self.effect_names:
            effect, p = key.split(".")
            b = EFFECTS[effect].bounds[p]
            names.append(key), lo.append(b[0]), hi.append(b[1]), scale.append(EFFECTS[effect].scales[p])
            x0.append(self.effect_start[key])
        self.names = tuple(names)
        self.scale = np.array(scale)
        self.lower = np.array(lo) / self.scale
        self.upper = np.array(hi) / self.scale
        self.x0 = np.clip(np.array(x0) / self.scale, self.lower, self.upper)

    def unpack(self, x):
        values = np.clip(x, self.lower, self.upper) * self.scale
        k = len(self.free)
        leaf = self.start.replace(**{name: float(v) for name, v in zip(self.free, values[:k])})
        params = {key: float(v) for key, v in self.effect_start.items()}
        params.update({key: float(v) for key, v in zip(self.effect_names, values[k:])})
        return leaf, params


def _measurement(wavelength_nm, reflectance, transmittance, mask):
    wl = np.asarray(wavelength_nm, dtype=float)
    r = np.asarray(reflectance, dtype=float)
    t = np.asarray(transmittance, dtype=float)
    use = np.isfinite(r) & np.isfinite(t)
    if mask is not None:
        use &= np.asarray(mask, dtype=bool)
    return wl, r, t, use


def fit_leaf(
    wavelength_nm,
    reflectance,
    transmittance,
    effects: Sequence[str] = ("multiple_scattering", "sphere_detection"),
    *,
    free: Sequence[str] = DEFAULT_FREE,
    start: LeafBiochemistry | None = None,
    effect_start: Mapping[str, float] | None = None,
    mask=None,
    engine: Callable | None = None,
    max_nfev: int = 400,
    coefficients: ProspectCoefficients | None = None,
) -> FitResult:
    """Fit ``effects`` + biochemistry to one leaf's R and T (unweighted least squares).

    ``mask``: boolean array, points to fit (default all finite ones); ``start``:
    the initial leaf (default :class:`LeafBiochemistry()`), whose non-free fields
    are kept; ``engine``: slab model passed to :func:`harness.loop.effects.simulate`;
    ``coefficients``: the specific absorption coefficients (default PROSPECT-D's; e.g. the
    slab's own, :func:`harness.model.prospect_coefficients.read_slab_coefficients`).
    Bounded trust-region reflective least squares (scipy), variables scaled by
    :data:`harness.model.biochemistry.SCALES`, forward-difference Jacobian taken stage by stage
    (:func:`harness.loop.jacobian.chain_jacobian`: the depth fields by the chain rule through
    the optical depths, each other parameter from the first stage of the chain it reaches).
    """
    start_time = time.perf_counter()
    wl, r, t, use = _measurement(wavelength_nm, reflectance, transmittance, mask)
    if not use.any():
        raise ValueError("no finite, unmasked points to fit")
    problem = _Problem(effects, free, start or LeafBiochemistry(), effect_start or {})
    wl_fit = wl[use]
    counter = [0]
    last = {}  # the chain at the last evaluated x: scipy asks for the Jacobian where it just evaluated

    def stages_at(x):
        key = x.tobytes()
        if key not in last:
            leaf, ep = problem.unpack(x)
            last.clear()
            last[key] = run_chain(leaf, wl_fit, problem.effects, ep, engine=engine, coefficients=coefficients)
        return last[key]

    def residuals(x):
        counter[0] += 1
        sim = stages_at(x).simulation
        return np.concatenate([sim.reflectance - r[use], sim.transmittance - t[use]])

    def jacobian(x):
        counter[0] += chain_runs(problem.names, problem.effects)
        return chain_jacobian(stages_at(x), x, problem.names, problem.scale, problem.lower, problem.upper, problem.unpack,
                              rel_step=DIFF_STEP)

    solution = least_squares(residuals, problem.x0, jac=jacobian, bounds=(problem.lower, problem.upper),
                             method="trf", max_nfev=max_nfev, x_scale=1.0)
    leaf, ep = problem.unpack(solution.x)
    sim = simulate(leaf, wl, problem.effects, ep, engine=engine, coefficients=coefficients)
    res_r = np.where(use, sim.reflectance - r, np.nan)
    res_t = np.where(use, sim.transmittance - t, np.nan)
    rss = float(np.nansum(res_r**2) + np.nansum(res_t**2))
    return FitResult(
        effects=problem.effects, leaf=leaf, effect_params=ep, free=tuple(free), wavelength_nm=wl,
        model_r=sim.reflectance, model_t=sim.transmittance, residual_r=res_r, residual_t=res_t,
        rmse_r=rmse(res_r), rmse_t=rmse(res_t),
        rss=rss, n_points=int(2 * use.sum()), n_params=len(problem.names),
        seconds=time.perf_counter() - start_time, evaluations=counter[0],
        success=bool(solution.success), message=str(solution.message), engine=engine,
    )


@dataclass(frozen=True)
class Verification:
    """A fitted leaf re-evaluated with another slab engine at ``wavelength_nm``."""

    wavelength_nm: np.ndarray
    fit_r: np.ndarray
    fit_t: np.ndarray
    engine_r: np.ndarray
    engine_t: np.ndarray
    max_abs_difference: float
    seconds: float


def verify_fit(fit: FitResult, engine: Callable, wavelength_nm=None) -> Verification:
    """Evaluate ``fit``'s leaf with ``engine`` (e.g. exact adding-doubling or POV-Ray).

    ``wavelength_nm``: default every 50 nm of the fit's range.  With the
    ``bandpass`` effect on, the engine runs on the 1 nm grid around each point,
    so choose few wavelengths for a slow engine.
    """
    wl = np.asarray(wavelength_nm if wavelength_nm is not None
                    else np.arange(fit.wavelength_nm.min(), fit.wavelength_nm.max() + 1, 50.0), dtype=float)
    fitted = simulate(fit.leaf, wl, fit.effects, fit.effect_params, engine=fit.engine)
    start = time.perf_counter()
    other = simulate(fit.leaf, wl, fit.effects, fit.effect_params, engine=engine)
    seconds = time.perf_counter() - start
    diff = max(np.abs(other.reflectance - fitted.reflectance).max(),
               np.abs(other.transmittance - fitted.transmittance).max())
    return Verification(wl, fitted.reflectance, fitted.transmittance, other.reflectance,
                        other.transmittance, float(diff), seconds)


# --------------------------------------------------------------------------- diagnosis


@dataclass(frozen=True)
class Diagnosis:
    """Where a fit's residuals are and which effect's signature explains them.

    ``region_rmse``: {region: (rmse R, rmse T)}.  ``mean_r``, ``mean_t``: mean
    residuals (biases).  ``sum_rmse``, ``difference_rmse``: RMSE of the residuals
    of R + T (absorption errors) and of R - T (scattering/surface errors).
    ``lag1_autocorrelation``: of the R and T residuals (spectral structure; 0 for
    white noise).  ``explained``: {effect: fraction of the residual sum of squares
    removed by a linear step along that effect's signature}, best first.
    """

    region_rmse: Mapping[str, tuple[float, float]]
    mean_r: float
    mean_t: float
    sum_rmse: float
    difference_rmse: float
    lag1_autocorrelation: float
    explained: Mapping[str, float]


def lag1_autocorrelation(fit: FitResult) -> float:
    """Lag-1 autocorrelation of the residuals, R and T series pooled."""
    num = den = 0.0
    for res in (fit.residual_r, fit.residual_t):
        x = res[np.isfinite(res)]
        x = x - x.mean()
        num += float(np.sum(x[1:] * x[:-1]))
        den += float(np.sum(x * x))
    return num / den if den > 0 else 0.0


def _signature(fit: FitResult, effect: str, mask) -> np.ndarray:
    """Columns: change of the model (R then T at the fitted points) per unit of each parameter
    of ``fit`` plus ``effect`` (the effect switched on at its defaults, then stepped)."""
    wl = fit.wavelength_nm
    use = np.isfinite(fit.residual_r)
    wl_fit = wl[use]
    effects = fit.effects + (effect,)
    params = dict(fit.effect_params)
    params.update(EFFECTS[effect].defaults and {f"{effect}.{p}": v for p, v in EFFECTS[effect].defaults.items()})

    def model(leaf, ep):
        s = simulate(leaf, wl_fit, effects, ep, engine=fit.engine)
        return np.concatenate([s.reflectance, s.transmittance])

    base_now = np.concatenate([fit.model_r[use], fit.model_t[use]])
    on = model(fit.leaf, params)
    columns = [on - base_now]
    for p, scale in EFFECTS[effect].scales.items():
        key = f"{effect}.{p}"
        step = 0.05 * scale
        lo, hi = EFFECTS[effect].bounds[p]
        stepped = dict(params)
        stepped[key] = min(hi, params[key] + step)
        columns.append((model(fit.leaf, stepped) - on) / (stepped[key] - params[key]))
    return np.column_stack(columns)


def _fit_jacobian(fit: FitResult) -> np.ndarray:
    use = np.isfinite(fit.residual_r)
    wl_fit = fit.wavelength_nm[use]
    base = np.concatenate([fit.model_r[use], fit.model_t[use]])
    cols = []
    # the biochemistry; effect columns come from _signature
    for name in fitted_fields((f for f in fit.free if "." not in f), fit.effects):
        lo, hi = BOUNDS[name]
        step = 0.01 * SCALES[name]
        value = getattr(fit.leaf, name)
        new = value + step if value + step <= hi else value - step
        s = simulate(fit.leaf.replace(**{name: new}), wl_fit, fit.effects, fit.effect_params, engine=fit.engine)
        cols.append((np.concatenate([s.reflectance, s.transmittance]) - base) / (new - value))
    return np.column_stack(cols)


def diagnose(fit: FitResult, candidates: Sequence[str] = CANDIDATE_EFFECTS) -> Diagnosis:
    """Residual diagnosis of ``fit`` (see :class:`Diagnosis`)."""
    wl = fit.wavelength_nm
    regions = {}
    for name, in_region in region_masks(wl).items():
        sel = in_region & np.isfinite(fit.residual_r)
        if sel.any():
            regions[name] = (rmse(fit.residual_r[sel]), rmse(fit.residual_t[sel]))
    use = np.isfinite(fit.residual_r)
    rr, tt = fit.residual_r[use], fit.residual_t[use]
    residual = np.concatenate([rr, tt])
    jac = _fit_jacobian(fit)
    explained = {}
    for effect in candidates:
        if effect in fit.effects:
            continue
        design = np.column_stack([jac, _signature(fit, effect, use)])
        coef, *_ = np.linalg.lstsq(design, -residual, rcond=None)
        base_coef, *_ = np.linalg.lstsq(jac, -residual, rcond=None)
        rss_effect = float(np.sum((residual + design @ coef) ** 2))
        rss_base = float(np.sum((residual + jac @ base_coef) ** 2))
        explained[effect] = max(0.0, 1.0 - rss_effect / rss_base) if rss_base > 0 else 0.0
    explained = dict(sorted(explained.items(), key=lambda kv: -kv[1]))
    return Diagnosis(regions, float(rr.mean()), float(tt.mean()), rmse(rr + tt), rmse(rr - tt),
                     lag1_autocorrelation(fit), explained)


# --------------------------------------------------------------------------- scoring and the loop


@dataclass(frozen=True)
class CandidateScore:
    """One candidate model (``effects``) against the current one.

    ``delta_bic``: BIC(candidate) - BIC(current), both with the candidate's
    effective n (negative favours the candidate).  ``cv_rmse``: blocked-CV
    prediction RMSE of the candidate; ``cv_gain``: 1 - cv_rmse / current cv_rmse.
    """

    effects: tuple[str, ...]
    fit: FitResult
    delta_bic: float
    cv_rmse: float
    cv_gain: float


def cv_folds(wavelength_nm, use, folds: int, block_nm: float = 25.0) -> list[np.ndarray]:
    """Indices of the fitted points in each fold: contiguous blocks of ``block_nm``, dealt to
    the ``folds`` folds in turn (block i -> fold i mod folds).

    Short blocks keep every fold's training set spread over the whole spectrum (a
    fold without the visible could not see the pigments), while the points left
    out are whole blocks, longer than the correlation length of the residuals
    (a few nm), so a model cannot be rewarded for interpolating its noise.
    """
    wl = np.asarray(wavelength_nm, dtype=float)
    block = np.floor((wl - wl[use].min()) / block_nm).astype(int)
    return [np.flatnonzero(use & (block % folds == k)) for k in range(folds)]


def blocked_cv_rmse(wavelength_nm, reflectance, transmittance, effects, *, blocks: int = 5,
                    block_nm: float = 25.0, start: LeafBiochemistry | None = None, effect_start=None,
                    free=DEFAULT_FREE, mask=None, max_nfev: int = 200, engine=None) -> float:
    """RMSE of R and T predicted in each of ``blocks`` folds left out in turn (:func:`cv_folds`)."""
    wl, r, t, use = _measurement(wavelength_nm, reflectance, transmittance, mask)
    sq, count = 0.0, 0
    for part in cv_folds(wl, use, blocks, block_nm):
        if part.size == 0:
            continue
        train = use.copy()
        train[part] = False
        fit = fit_leaf(wl, r, t, effects, free=free, start=start, effect_start=effect_start,
                       mask=train, max_nfev=max_nfev, engine=engine)
        sim = simulate(fit.leaf, wl[part], fit.effects, fit.effect_params, engine=engine)
        sq += float(np.sum((sim.reflectance - r[part]) ** 2) + np.sum((sim.transmittance - t[part]) ** 2))
        count += 2 * part.size
    return float(np.sqrt(sq / count))


#: Spectral correlation length of a fit's residuals, nm, for the sampling-invariant count of
#: independent points (:func:`effective_points` with ``correlation_length_nm``).
CORRELATION_LENGTH_NM = 10.0


def effective_points(fit: FitResult, correlation_length_nm: float | None = None) -> float:
    """Independent residuals of ``fit``, for the BIC.

    Parameters
    ----------
    fit : FitResult
        The fit whose residuals are counted.
    correlation_length_nm : float, optional
        None: ``n (1 - rho) / (1 + rho)`` with rho the lag-1 autocorrelation of the
        residuals (clipped at 0), a first-order autoregressive correction that
        depends on the sampling step and the instrument's smoothing.  A length
        (nm): one point per ``correlation_length_nm`` of fitted spectrum in each
        of R and T (twice the number of such bins holding a fitted point), the
        same for a leaf sampled at 1, 2, 5 or 10 nm.

    Returns
    -------
    float
        At most the number of residuals and at least ``n_params + 2``.
    """
    if correlation_length_nm is None:
        rho = max(0.0, lag1_autocorrelation(fit))
        n = fit.n_points * (1.0 - rho) / (1.0 + rho)
    else:
        wl = fit.wavelength_nm[np.isfinite(fit.residual_r)]
        n = 2 * np.unique(np.floor((wl - wl.min()) / float(correlation_length_nm))).size if wl.size else 0
    return float(max(fit.n_params + 2, min(fit.n_points, n)))


def score_candidate(current: FitResult, effect: str, wavelength_nm, reflectance, transmittance, *,
                    current_cv: float | Callable[[], float] | None = None, cv_blocks: int = 5, mask=None,
                    n_effective: float | None = None, cv_if_bic_below: float | None = None,
                    correlation_length_nm: float | None = None) -> CandidateScore:
    """Fit ``current.effects + (effect,)`` (started from ``current``) and score it.

    ``current_cv``: the current model's blocked-CV RMSE, or a callable returning it
    (computed here when None).  ``cv_if_bic_below``: skip the cross-validation
    (``cv_rmse``, ``cv_gain`` NaN) when ``delta_bic`` is not below this value.
    """
    effects = current.effects + (effect,)
    # two starts: the current fit (nested models) and the default leaf (an effect such as the
    # surface shifts every concentration, and from the current fit the optimiser can stall)
    fits = [fit_leaf(wavelength_nm, reflectance, transmittance, effects, free=current.free,
                     start=leaf, effect_start=current.effect_params, mask=mask, engine=current.engine)
            for leaf in (current.leaf, LeafBiochemistry(g=current.leaf.g, thickness=current.leaf.thickness))]
    fit = min(fits, key=lambda f: f.rss)
    n_eff = effective_points(fit, correlation_length_nm) if n_effective is None else n_effective
    score = CandidateScore(effects, fit, float(fit.bic(n_eff) - current.bic(n_eff)), float("nan"), float("nan"))
    if cv_blocks and (cv_if_bic_below is None or score.delta_bic < cv_if_bic_below):
        if current_cv is None:
            current_cv = blocked_cv_rmse(wavelength_nm, reflectance, transmittance, current.effects,
                                         blocks=cv_blocks, start=current.leaf, effect_start=current.effect_params,
                                         free=current.free, mask=mask, engine=current.engine)
        score = with_cv(score, wavelength_nm, reflectance, transmittance, current_cv, blocks=cv_blocks, mask=mask)
    return score


def with_cv(score: CandidateScore, wavelength_nm, reflectance, transmittance,
            current_cv: float | Callable[[], float], *, blocks: int = 5, mask=None) -> CandidateScore:
    """``score`` with its blocked-CV RMSE, and its gain over ``current_cv`` (a value or a callable)."""
    fit = score.fit
    cv = blocked_cv_rmse(wavelength_nm, reflectance, transmittance, score.effects, blocks=blocks,
                         start=fit.leaf, effect_start=fit.effect_params, free=fit.free, mask=mask,
                         engine=fit.engine)
    base = current_cv() if callable(current_cv) else current_cv
    return dataclasses.replace(score, cv_rmse=float(cv), cv_gain=float(1.0 - cv / base if base > 0 else 0.0))


@dataclass(frozen=True)
class LoopStep:
    """One round of the loop: the candidates scored and the one accepted (or None)."""

    current: tuple[str, ...]
    diagnosis: Diagnosis
    scores: tuple[CandidateScore, ...]
    accepted: str | None


@dataclass(frozen=True)
class LoopResult:
    """The loop's outcome: the effects it added, in order, and the final fit.

    ``initial``: the fit of the base model the loop started from.
    """

    base_effects: tuple[str, ...]
    added: tuple[str, ...]
    final: FitResult
    steps: tuple[LoopStep, ...]
    seconds: float
    initial: FitResult | None = None
    verdict: Verdict | None = None  # the final fit against the noise
    #: (effects, BIC) of each branch's final fit where alternative structures were tried
    #: (:func:`closed_loop`), the outcome's among them; empty otherwise.
    branches: tuple[tuple[tuple[str, ...], float], ...] = ()

    @property
    def effects(self) -> tuple[str, ...]:
        return self.final.effects

    def branch_summary(self) -> str:
        """The branches as one table cell: ``effects BIC`` of each, ``; `` between them (``-``: none).
        The effects are those beyond the base; ``slab`` where a branch added none."""
        if not self.branches:
            return "-"
        return "; ".join(f"{'+'.join(e for e in effects if e not in self.base_effects) or 'slab'} {bic:.1f}"
                         for effects, bic in self.branches)


def closed_loop(
    wavelength_nm,
    reflectance,
    transmittance,
    *,
    base_effects: Sequence[str] = ("multiple_scattering", "sphere_detection"),
    candidates: Sequence[str] = CANDIDATE_EFFECTS,
    free: Sequence[str] = DEFAULT_FREE,
    start: LeafBiochemistry | None = None,
    bic_threshold: float = 10.0,
    cv_blocks: int = 5,
    cv_min_gain: float = 0.02,
    max_steps: int = 5,
    mask=None,
    engine=None,
    noise: NoiseEstimate | None = None,
    verdict_ratio: float = VERDICT_RATIO,
    stop_ratio: float | None = None,
    structure_ratio: float | None = None,
    correlation_length_nm: float | None = None,
    cv_all: bool = True,
) -> LoopResult:
    """Greedy forward selection of effects (module docstring).

    ``engine``: the multiple-scattering slab engine of every fit (default: the
    adding-doubling tables interpolated in g, :func:`harness.loop.effects.simulate`'s
    default; :class:`harness.render.slab_table.RenderedSlabTable` for POV-Ray).
    ``noise``: the measurement's noise (:mod:`harness.loop.noise`; default
    :func:`harness.loop.noise.estimate_noise` of the spectrum).
    ``correlation_length_nm``: how the BIC counts independent points
    (:func:`effective_points`; None: the lag-1 autocorrelation).  ``cv_all``:
    cross-validate every candidate that passes the BIC test (the step tables then
    hold each one's CV gain), or, False, only in BIC order until one passes.

    The loop stops as soon as the current fit's noise ratio is at most ``stop_ratio``
    (default ``verdict_ratio``; :func:`harness.loop.verdict.judge`): an effect cannot
    be needed where nothing is left to explain.  A ``stop_ratio`` below ``verdict_ratio``
    (0: never; the loop then stops only when no candidate passes) lets the tests below
    look for an effect in a residual that is still read as noise but is larger than noise
    (a 5-8 nm bandpass on a smooth spectrum leaves 1.03-1.08 x the noise).  Otherwise a
    candidate is accepted when ``delta_bic < -bic_threshold`` and (with ``cv_blocks`` > 0)
    ``cv_gain > cv_min_gain``; among those the lowest BIC wins.

    Alternative structures (:data:`ALTERNATIVE_STRUCTURES` among ``candidates``, e.g. the
    pile of plates, which excludes the slab's own surface and layers) are not raced
    greedily against the slab's effects: one step cannot see that the slab with two
    effects beats the alternative with none.  The slab's effects are selected first;
    where their outcome is above ``structure_ratio`` x the noise (default: the stop), each
    alternative gets a selection of its own (it, then the candidates compatible with it),
    and the final fit with the lowest BIC
    (one count of effective points, the slab branch's) is the loop's outcome; the others
    are kept in :attr:`LoopResult.branches`.
    """
    t0 = time.perf_counter()
    if noise is None:
        noise = estimate_noise(wavelength_nm, reflectance, transmittance)
    stop = verdict_ratio if stop_ratio is None else stop_ratio
    try_structures_above = stop if structure_ratio is None else structure_ratio

    def judged(fit: FitResult) -> Verdict:
        return judge(fit.wavelength_nm, fit.residual_r, fit.residual_t, noise, threshold=verdict_ratio)

    initial = fit_leaf(wavelength_nm, reflectance, transmittance, base_effects, free=free,
                       start=start, mask=mask, engine=engine)
    cv_of: dict[tuple[str, ...], float] = {}  # blocked-CV RMSE by effect set, computed when first needed

    def select(current: FitResult, pool: Sequence[str], required: str | None = None):
        """Greedy selection from ``current`` over ``pool``; ``required``: the branch's structure,
        which must be its first effect (the branch ends if it is not accepted)."""
        steps, added = [], []

        def current_cv() -> float:
            if current.effects not in cv_of:
                cv_of[current.effects] = blocked_cv_rmse(
                    wavelength_nm, reflectance, transmittance, current.effects, blocks=cv_blocks,
                    start=current.leaf, effect_start=current.effect_params, free=free, mask=mask, engine=engine)
            return cv_of[current.effects]

        for _ in range(max_steps):
            if required is not None and not added:
                remaining = [required]  # the branch's structure first (its base is not explained)
            else:
                remaining = [e for e in pool if e not in current.effects and compatible(current.effects + (e,))]
                if not remaining or judged(current).ratio <= stop:
                    break
            diagnosis = diagnose(current, remaining)
            # the cross-validation (cv_blocks refits) only where the BIC test passes: it cannot change the
            # outcome elsewhere; with cv_all False, only in BIC order until one candidate passes it (the
            # same choice with fewer refits)
            scores = [
                score_candidate(current, e, wavelength_nm, reflectance, transmittance, current_cv=current_cv,
                                cv_blocks=cv_blocks if cv_all else 0, mask=mask, cv_if_bic_below=-bic_threshold,
                                correlation_length_nm=correlation_length_nm)
                for e in remaining
            ]
            if cv_blocks and not cv_all:
                for k in sorted(range(len(scores)), key=lambda i: scores[i].delta_bic):
                    if not scores[k].delta_bic < -bic_threshold:
                        break
                    scores[k] = with_cv(scores[k], wavelength_nm, reflectance, transmittance, current_cv,
                                        blocks=cv_blocks, mask=mask)
                    if scores[k].cv_gain > cv_min_gain:
                        break
            if cv_blocks and not steps and required is None:  # ... and, at the first step, for the lowest
                # BIC: the report's evidence on leaves where the loop adds nothing
                k = min(range(len(scores)), key=lambda i: scores[i].delta_bic)
                if not np.isfinite(scores[k].cv_rmse):
                    scores[k] = with_cv(scores[k], wavelength_nm, reflectance, transmittance, current_cv,
                                        blocks=cv_blocks, mask=mask)
            scores = tuple(scores)
            ok = [s for s in scores if s.delta_bic < -bic_threshold and (not cv_blocks or s.cv_gain > cv_min_gain)]
            best = min(ok, key=lambda s: s.delta_bic) if ok else None
            steps.append(LoopStep(current.effects, diagnosis, scores, best.effects[-1] if best else None))
            if best is None:
                break
            added.append(best.effects[-1])
            current = best.fit
            cv_of[current.effects] = best.cv_rmse
        return tuple(added), current, tuple(steps)

    slab_pool = [e for e in candidates if e not in ALTERNATIVE_STRUCTURES]
    # only structures the base can carry (the pile of plates needs the sphere)
    structures = [e for e in candidates if e in ALTERNATIVE_STRUCTURES and compatible(tuple(base_effects) + (e,))]
    added, final, steps = select(initial, slab_pool)
    branches = []
    if structures and judged(final).ratio > try_structures_above:
        n_eff = effective_points(final, correlation_length_nm)
        outcomes = [(added, final, steps)]
        for structure in structures:
            outcome = select(initial, slab_pool, required=structure)
            if outcome[0]:
                outcomes.append(outcome)
        best = min(outcomes, key=lambda o: o[1].bic(n_eff))
        branches = [(o[1].effects, float(o[1].bic(n_eff))) for o in outcomes]
        added, final, steps = best
    return LoopResult(tuple(base_effects), tuple(added), final, tuple(steps), time.perf_counter() - t0,
                      initial, judged(final), tuple(branches))


def retrieval_summary(estimated: Sequence[float], measured: Sequence[float]) -> dict[str, float]:
    """RMSE, bias and R^2 (1 - SS_res / SS_tot) of estimates against measurements (finite pairs)."""
    e = np.asarray(estimated, dtype=float)
    m = np.asarray(measured, dtype=float)
    ok = np.isfinite(e) & np.isfinite(m)
    e, m = e[ok], m[ok]
    if not ok.any():  # e.g. a run without the PROSPECT-D anchor: nothing to score, and no warning
        return {"n": 0, "rmse": float("nan"), "bias": float("nan"), "r2": float("nan"), "r2_corr": float("nan")}
    ss_tot = float(np.sum((m - m.mean()) ** 2))
    return {
        "n": int(ok.sum()),
        "rmse": rmse(e - m),
        "bias": float(np.mean(e - m)),
        "r2": float(1.0 - np.sum((e - m) ** 2) / ss_tot) if ss_tot > 0 else float("nan"),
        "r2_corr": float(np.corrcoef(e, m)[0, 1] ** 2) if ok.sum() > 2 else float("nan"),
    }
