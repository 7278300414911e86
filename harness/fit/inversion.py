"""Per-wavelength inversion: leaf parameters whose rendered R and T match a target.

HyperBlend (Riihiaho et al. 2022, section 2.2) fits each wavelength on its own
with ``scipy.optimize.least_squares`` and one Blender render per evaluation.
Here all wavelengths (and all leaves) are independent problems solved in
lockstep by one batched, bounded Levenberg-Marquardt: **every iteration sends
the evaluations of all unfinished problems to the forward model as one batch**
(one :func:`harness.render.forward.forward` call), so the renderer's fixed cost is
paid once per iteration, not once per wavelength.

The optimiser (:func:`invert`)
------------------------------
Per problem, residual f(x) - y with y = (R, T) measured, cost
C(u) = |f - y|^2 / 2 + prior_weight^2 |u - u0|^2 / 2 in the unit box u of the
parameterisation's search bounds (u0: the starting point).

* Jacobians are taken in the three *physical* coordinates q = (tau_a, tau_s, g)
  -- a forward-difference stencil of three extra evaluations -- and chained with
  the analytic dq/dx of the parameterisation (:mod:`harness.model.hyperblend`), so the
  four HyperBlend parameters cost no more than three physical ones, and the
  stencil's two depth points share the g of the centre and pack onto its tile.
* ``jacobian="broyden"`` (default): after the first stencil each iteration
  evaluates only the trial point (1 evaluation per problem) and updates the
  Jacobian by Broyden's rank-one secant formula; a problem asks for a fresh
  stencil (4 evaluations) after a rejected or poor step, every ``refresh``
  iterations, and before it may be declared stationary.
  ``jacobian="fd"``: a stencil at every trial point.
* Steps solve (J^T J + w^2 I + mu I) du = -g with an active set for the box
  bounds, then clip; mu is Nielsen's damping update.
* Statuses: ``converged`` (max(|R - R_m|, |T - T_m|) <= tol), ``stationary``
  (a step with a fresh Jacobian no longer reduces the cost by a fraction
  ``ftol``: the closest reachable point when the target is out of reach),
  ``max-iterations``, and ``skipped`` (NaN target).

Degeneracy.  R and T are two numbers; q has three and HyperBlend's x four, so
the solution set is a curve in q and a surface in x.  Levenberg-Marquardt steps
are minimum-norm: to first order they have no component along the null
directions, so the fit stays close to the start along them, and the weak prior
(``prior_weight``, default 1e-3, which biases R and T by about 1e-5) makes
"closest to the start" the criterion where curvature would otherwise let it
drift.  The starting guess (polynomials in absorption, :func:`fit_starting_guess`,
the paper's Figure 3, or an interpolating table of real renders,
:class:`harness.fit.surfaces.ParameterTable`) therefore decides *which* of the
equivalent parameter sets is reported, and with it the smoothness of the
parameter spectra.

Forward models.  A model is any ``model(params: LeafParams) ->
ReflectanceTransmittance``.  :func:`make_model` builds the POV-Ray one,
:class:`RenderModel`, for single scattering (POV-Ray's media) or multiple
scattering (successive orders, :mod:`harness.render.multiple_scattering`);
:class:`harness.render.tabulated.TabulatedModel` interpolates a table of such
renders.  :class:`CountingModel` counts calls, evaluations and renders.
:func:`closed_form_model` is the exact single-scattering solution (no renders),
for optimiser logic and evaluation counts, and the surrogate of ``invert(...,
surrogate=closed_form_model)``: the search runs on it and renders only correct
it (:mod:`harness.fit.space_mapping`).

Progress and messages.  :func:`invert` counts finished problems on a
:class:`harness.progress.Progress` and logs each batch at DEBUG level to this
module's logger.

References
----------
K. Levenberg (1944), Q. Appl. Math. 2, 164; D. W. Marquardt (1963), J. SIAM 11, 431.
C. G. Broyden (1965), "A class of methods for solving nonlinear simultaneous
equations", Math. Comp. 19, 577.
H. B. Nielsen (1999), "Damping parameter in Marquardt's method", report
IMM-REP-1999-05, Technical University of Denmark.
R. A. Riihiaho, T. Rossi, I. Pölönen (2022), "HyperBlend: simulating spectral
reflectance and transmittance of leaf tissue with Blender", ISPRS Annals
V-3-2022.
"""

from __future__ import annotations

import logging
import time
import warnings
import weakref
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from harness.render import forward as forward_module
from harness.model.hyperblend import (
    MAX_DEPTH,
    MAX_G,
    PHYSICAL_SCALE,
    HyperBlendParameterisation,
    Parameterisation,
    parameterisation as get_parameterisation,
    physical_to_leaf,
)
from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance
from harness.scene.batch import MediaQuality
from harness.physics.single_scattering import slab_single_scattering
from harness.progress import NO_PROGRESS, Progress
from harness.tools import rmse

_log = logging.getLogger(__name__)

__all__ = [
    "CONVERGED", "GRID_DEPTHS", "GRID_G", "GRID_LOG_OFFSET", "GRID_WINDOW", "MAX_ITERATIONS", "RUNNING",
    "SCATTERING_MODELS", "SKIPPED", "STATIONARY", "CountingModel", "ForwardModel", "InversionResult", "RenderModel",
    "RenderedGrid", "StartingGuess", "TargetError", "check_targets", "closed_form_model", "fit_starting_guess", "in_reach",
    "into_reach", "invert", "make_model", "negligible_gain", "polynomials_from_fit", "result_over_targets", "starting_guess_targets",
    "starting_points", "within_tolerance",
]

ForwardModel = Callable[[LeafParams], ReflectanceTransmittance]
#: Scattering models understood by :func:`make_model`.
SCATTERING_MODELS = ("single", "multiple")

CONVERGED, STATIONARY, MAX_ITERATIONS, SKIPPED, RUNNING = (
    "converged", "stationary", "max-iterations", "skipped", "running",
)


class TargetError(ValueError):
    """A target R, T pair that no leaf can have (negative, or R + T > 1)."""


# --------------------------------------------------------------------------- models


class RenderModel:
    """POV-Ray forward model for one scattering model: ``model(params) -> ForwardResult``.

    An optimiser calls it once per iteration, so it keeps one render backend
    (:mod:`harness.render.backend`) for all its calls instead of letting each
    :func:`harness.render.forward.forward` call choose, and perhaps start, its own:
    ``backend`` if given (the caller closes it); else a backend opened on the
    first call by :func:`harness.render.backend.get_backend` -- for a named
    ``scheduler`` (or ``$POVLEAF_SCHEDULER``; "local" starts a LocalCluster) a
    Dask client, otherwise an in-process pool of ``RENDERS_PER_WORKER * workers``
    POV-Ray processes.  Close what it opened with :meth:`close` or by using the
    model as a context manager (``with make_model(...) as model:``).  A model
    dropped while open closes its backend when collected and warns
    (``ResourceWarning``); an error in that close is reported, not hidden.

    Parameters
    ----------
    scattering : {"single", "multiple"}
        :func:`harness.render.forward.forward`'s scattering model.
    quality : MediaQuality, optional
        Media sampling of the renders.
    cache : RenderCache, optional
        Render cache; default :func:`harness.render.cache.default_cache_dir`.
    workers : int, optional
        Local worker processes (default: the CPUs).
    timeout_s : float
        Wall-clock limit of one POV-Ray process, s.
    scheduler : str, optional
        A Dask scheduler address or "local".
    backend : Backend, optional
        An open backend to render on; overrides ``workers`` and ``scheduler``.
    detector : {"nadir", "hemispherical"}
        HyperBlend's cameras, or an integrating sphere (as the ANGERS
        measurements; multiple scattering only).
    """

    def __init__(self, scattering: str = "single", quality: MediaQuality | None = None, *,
                 cache=None, workers: int | None = None, timeout_s: float = 600.0,
                 scheduler: str | None = None, backend=None, detector: str = "nadir"):
        if scattering not in SCATTERING_MODELS:
            raise ValueError(f"unknown scattering model {scattering!r}; expected one of {SCATTERING_MODELS}")
        self.scattering = scattering
        self.quality = quality or MediaQuality()
        self.cache = cache
        self.workers = workers
        self.timeout_s = timeout_s
        self.scheduler = scheduler
        self.backend = backend
        self._opened = None
        self._finalizer = None
        self.detector = detector
        self._kwargs = {"scattering": scattering, "detector": detector}

    def _backend(self):
        if self.backend is not None:
            return self.backend
        if self._opened is None:
            from harness.render import backend as backends

            self._opened = backends.get_backend(self.scheduler, self.workers, cluster=False)
            self._finalizer = weakref.finalize(self, _close_dropped, self._opened)
            self._finalizer.atexit = False  # at exit the process ends, and Dask closes its clients itself
        return self._opened

    def __call__(self, params: LeafParams) -> ReflectanceTransmittance:
        kwargs = dict(self._kwargs, backend=self._backend())
        return forward_module.forward(
            params, self.quality, cache=self.cache, workers=self.workers, timeout_s=self.timeout_s, **kwargs
        )

    def close(self) -> None:
        """Close the backend this model opened (not one it was given); errors propagate."""
        opened, self._opened = self._opened, None
        if self._finalizer is not None:
            self._finalizer.detach()
            self._finalizer = None
        if opened is not None:
            opened.close()

    def __enter__(self) -> "RenderModel":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"RenderModel(scattering={self.scattering!r}, detector={self.detector!r}, quality={self.quality})"


def _close_dropped(backend) -> None:
    """Fallback of :class:`RenderModel`: close the backend of a model collected while open."""
    warnings.warn(f"a RenderModel was dropped without close(); closing its {backend!r}", ResourceWarning,
                  stacklevel=2)
    backend.close()


def make_model(scattering: str = "single", quality: MediaQuality | None = None, **kwargs) -> RenderModel:
    """The POV-Ray forward model of ``scattering``.

    Parameters
    ----------
    scattering : {"single", "multiple"}
        Scattering model.
    quality : MediaQuality, optional
        Media sampling of the renders.
    **kwargs
        :class:`RenderModel`'s keywords (cache, workers, timeout_s, scheduler, backend, detector).

    Returns
    -------
    RenderModel
        Close it (or use it in a ``with`` block) when done.
    """
    return RenderModel(scattering, quality, **kwargs)


def closed_form_model(params: LeafParams) -> ReflectanceTransmittance:
    """Exact single scattering (no renders): for optimiser tests and evaluation counts.

    Parameters
    ----------
    params : LeafParams
        The N slabs.

    Returns
    -------
    ReflectanceTransmittance
        Nadir R and T factors (dimensionless) of :func:`harness.physics.single_scattering.slab_single_scattering`.
    """
    return slab_single_scattering(params)


class CountingModel:
    """Wraps a model; counts forward calls, evaluations, renders and wall time.

    Attributes
    ----------
    calls : int
        Forward calls.
    evaluations : int
        Slabs evaluated over all calls.
    renders : list of RenderRecord
        First-order batch renders of the calls (cached ones included).
    wall_s : float
        Wall time spent inside the model, s.
    batch_sizes : list of int
        Slabs per call.
    transport_renders : int
        Successive-orders renders (``forward(..., scattering="multiple")``).
    """

    def __init__(self, model: ForwardModel):
        self.model = model
        self.calls = 0
        self.evaluations = 0
        self.renders: list = []
        self.wall_s = 0.0
        self.batch_sizes: list[int] = []
        self.transport_renders = 0

    def __call__(self, params: LeafParams) -> ReflectanceTransmittance:
        start = time.perf_counter()
        result = self.model(params)
        self.wall_s += time.perf_counter() - start
        self.calls += 1
        self.evaluations += len(params)
        self.batch_sizes.append(len(params))
        self.renders.extend(getattr(result, "renders", ()))
        orders = getattr(result, "multiple_scattering", None)
        self.transport_renders += int(getattr(orders, "renders", 0) or 0)
        return result

    @property
    def render_count(self) -> int:
        """POV-Ray renders requested: first-order batches plus multiple-scattering transport renders."""
        return len(self.renders) + self.transport_renders

    @property
    def rendered(self) -> int:
        """Renders actually run (not served from the cache)."""
        return sum(1 for r in self.renders if not getattr(r, "cached", False))

    @property
    def scattering(self) -> str:
        """The wrapped model's scattering model, "custom" when it does not say."""
        return getattr(self.model, "scattering", "custom")


# --------------------------------------------------------------------------- targets


def check_targets(reflectance, transmittance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets as flat float arrays, and which of them to fit.

    Parameters
    ----------
    reflectance, transmittance : array_like, shape (W,)
        Target R and T factors (dimensionless).

    Returns
    -------
    r, t : ndarray, shape (W,)
    valid : ndarray of bool, shape (W,)
        False where R or T is NaN (the target is skipped).

    Raises
    ------
    TargetError
        Unequal lengths, a negative value, R + T > 1 (beyond 1e-12), or an infinity.
    """
    r = np.asarray(reflectance, dtype=float).reshape(-1)
    t = np.asarray(transmittance, dtype=float).reshape(-1)
    if r.shape != t.shape:
        raise TargetError(f"reflectance has {r.size} values, transmittance {t.size}")
    valid = np.isfinite(r) & np.isfinite(t)
    problems = [
        (valid & (r < 0), "negative reflectance"),
        (valid & (t < 0), "negative transmittance"),
        (valid & (r + t > 1.0 + 1e-12), "R + T > 1"),
        (np.isinf(r) | np.isinf(t), "infinite target"),
    ]
    for bad, what in problems:
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise TargetError(f"target {i}: {what} (R = {r[i]!r}, T = {t[i]!r}); targets need R, T >= 0 and R + T <= 1")
    return r, t, valid


# --------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class InversionResult:
    """Fitted parameters of W independent (R, T) targets.

    Arrays have one row per target; NaN where the target was skipped.  R and T
    are reflectance and transmittance factors (dimensionless).
    """

    parameterisation: Parameterisation
    x: np.ndarray  # (W, n) fitted parameters, in the parameterisation's units
    x0: np.ndarray  # (W, n) starting points
    reflectance: np.ndarray  # (W,) model R at x
    transmittance: np.ndarray  # (W,) model T at x
    target_reflectance: np.ndarray  # (W,)
    target_transmittance: np.ndarray  # (W,)
    status: np.ndarray  # (W,) str: converged, stationary, max-iterations or skipped
    iterations: np.ndarray  # (W,) batches the problem took part in
    evaluations: np.ndarray  # (W,) forward evaluations spent on the problem
    forward_calls: int
    total_evaluations: int
    renders: int  # POV-Ray renders requested (cached ones included; multiple-scattering transport renders too)
    rendered: int  # first-order batch renders actually rendered (not from the cache)
    wall_s: float  # wall time of the inversion, s
    scattering: str = "custom"
    history: tuple = field(default=())  # per batch: dict(active=, evaluations=, wall_s=)
    surrogate_evaluations: int = 0  # evaluations of invert's ``surrogate`` (0 without one)

    @property
    def error_r(self) -> np.ndarray:
        """(W,) fitted minus target R."""
        return self.reflectance - self.target_reflectance

    @property
    def error_t(self) -> np.ndarray:
        """(W,) fitted minus target T."""
        return self.transmittance - self.target_transmittance

    @property
    def distance(self) -> np.ndarray:
        """(W,) Euclidean (R, T) distance of the fit from its target."""
        return np.hypot(self.error_r, self.error_t)

    @property
    def physical(self) -> np.ndarray:
        """(W, 3) q = (tau_a, tau_s, g) of the fit."""
        out = np.full((self.x.shape[0], 3), np.nan)
        ok = np.isfinite(self.x).all(axis=1)
        out[ok] = self.parameterisation.physical(self.x[ok])
        return out

    def rmse(self) -> tuple[float, float]:
        """RMSE of R and of T over the non-skipped targets."""
        ok = self.status != SKIPPED
        return rmse(self.error_r[ok]), rmse(self.error_t[ok])

    def counts(self) -> dict[str, int]:
        """Number of targets of each final status."""
        return {s: int((self.status == s).sum()) for s in (CONVERGED, STATIONARY, MAX_ITERATIONS, SKIPPED)}

    def take(self, index) -> "InversionResult":
        """The targets ``index`` (slice, mask or indices) of a batch; batch totals stay those of the whole."""
        pick = {name: getattr(self, name)[index] for name in (
            "x", "x0", "reflectance", "transmittance", "target_reflectance", "target_transmittance",
            "status", "iterations", "evaluations")}
        return replace(self, **pick)


# --------------------------------------------------------------------------- optimiser


def invert(
    reflectance,
    transmittance,
    parameterisation: Parameterisation | str = "hyperblend",
    *,
    model: ForwardModel | None = None,
    scattering: str = "single",
    start=None,
    tol: float = 2.5e-4,
    max_iterations: int = 30,
    jacobian: str = "broyden",
    step: float = 5e-3,
    prior_weight: float = 1e-3,
    ftol: float = 1e-3,
    refresh: int = 8,
    patience: int = 10,
    prior=None,
    surrogate: ForwardModel | None = None,
    corrections: int = 5,
    quality: MediaQuality | None = None,
    cache=None,
    workers: int | None = None,
    progress: Progress = NO_PROGRESS,
) -> InversionResult:
    """Fit leaf parameters to W targets (R, T) at once; one forward batch per iteration (with a
    ``surrogate``: one batch per correction).

    Parameters
    ----------
    reflectance, transmittance : array_like, shape (W,)
        Target reflectance and transmittance factors (dimensionless); NaN pairs
        are skipped; R, T >= 0 and R + T <= 1.
    parameterisation : {"hyperblend", "physical"} or Parameterisation
        The coordinates x that are fitted (:mod:`harness.model.hyperblend`).
    model : callable, optional
        Forward model ``model(LeafParams) -> ReflectanceTransmittance``.  Default
        ``make_model(scattering, quality, cache=, workers=)``, closed on return.
    scattering : {"single", "multiple"}
        Scattering model of the default ``model``.
    start : None, array_like of shape (n,) or (W, n), or callable
        Starting points: None (the parameterisation's ``default_start``), an
        array, or ``start(R, T) -> (W, n)`` such as a :class:`StartingGuess`,
        :class:`RenderedGrid` or :class:`harness.fit.surfaces.ParameterTable`.
    tol : float
        A problem converges when max(|R - R_m|, |T - T_m|) <= tol (dimensionless).
    max_iterations : int
        Largest number of batches per problem after the first.
    jacobian : {"broyden", "fd"}
        Secant updates with a stencil when needed, or a stencil at every step.
    step : float
        Forward-difference step, a fraction of each physical coordinate's scale
        :data:`harness.model.hyperblend.PHYSICAL_SCALE` (6, 6, 1).
    prior_weight : float
        Weight of |u - u0| (unit box, dimensionless) in the cost; picks a point of
        the degenerate solution set.
    ftol : float
        A step with a fresh Jacobian that lowers the cost by less than this
        fraction ends the problem (``stationary``).
    refresh : int
        Broyden mode: a fresh stencil at least every this many iterations.
    patience : int
        A problem whose (R, T) distance fell by less than
        max(tol / 10, ftol * distance / 10) over this many batches is stationary.
    prior : None, array_like of shape (n,) or (W, n), or callable
        Centre of the prior term, in the parameterisation's units, as ``start``
        (clipped to the search box); default the starting points.
    surrogate : callable, optional
        A cheap model of the same physics (such as :func:`closed_form_model` for
        POV-Ray's single scattering).  The optimiser then runs on it, and
        ``model`` only corrects it: output space mapping
        (:func:`harness.fit.space_mapping.mapped_inversion`), a few model calls
        of one evaluation per target instead of one call per iteration.  The
        start defaults to a :class:`RenderedGrid` of the surrogate.
    corrections : int
        With a ``surrogate``: the largest number of corrections by ``model``.
    quality, cache, workers
        Passed to the default ``model``.
    progress : Progress
        Counts the problems that finish (:mod:`harness.progress`).

    Returns
    -------
    InversionResult
        Fitted parameters, their R and T, statuses and evaluation counts.  With
        a ``surrogate``, R and T are ``model``'s, ``iterations`` and
        ``evaluations`` count its calls per target, and ``surrogate_evaluations``
        the surrogate's evaluations.

    Raises
    ------
    TargetError
        For a target no leaf can have (negative, R + T > 1, infinite).
    """
    p = get_parameterisation(parameterisation)
    if jacobian not in ("broyden", "fd"):
        raise ValueError(f"jacobian must be 'broyden' or 'fd', got {jacobian!r}")
    if corrections < 0:
        raise ValueError(f"corrections must be >= 0, got {corrections}")
    if surrogate is not None:
        from harness.fit.space_mapping import mapped_inversion

        options = dict(tol=tol, max_iterations=max_iterations, jacobian=jacobian, step=step,
                       prior_weight=prior_weight, ftol=ftol, refresh=refresh, patience=patience)
        own = make_model(scattering, quality, cache=cache, workers=workers) if model is None else None
        try:
            return mapped_inversion(reflectance, transmittance, p, model=model if own is None else own,
                                    surrogate=surrogate,
                                    start=start, prior=prior, corrections=corrections, progress=progress, **options)
        finally:
            if own is not None:
                own.close()
    settings = _Settings(tol, max_iterations, jacobian, step * PHYSICAL_SCALE, prior_weight**2, ftol, refresh, patience)
    r_all, t_all, valid = check_targets(reflectance, transmittance)
    x0_all = starting_points(start, p, r_all, t_all, valid)
    prior_all = x0_all if prior is None else starting_points(prior, p, r_all, t_all, valid, "prior")
    own = model is None
    counting = CountingModel(make_model(scattering, quality, cache=cache, workers=workers) if own else model)
    start_time = time.perf_counter()
    state = _start(p, r_all, t_all, valid, x0_all, prior_all, settings)
    progress.start(state.size, f"fit {state.size} targets")
    try:
        _iterate(state, counting, settings, progress)
    finally:
        progress.close()
        if own:
            counting.model.close()
    result = _finish(state, counting, r_all, t_all, valid, x0_all, time.perf_counter() - start_time)
    _log.debug("inversion of %d targets: %s; %d forward calls, %d evaluations, %.1f s", r_all.size,
               result.counts(), result.forward_calls, result.total_evaluations, result.wall_s)
    return result


@dataclass(frozen=True, eq=False)
class _Settings:
    """The options of :func:`invert` the iteration uses."""

    tol: float  # max(|dR|, |dT|) of convergence
    max_iterations: int
    jacobian: str  # "broyden" or "fd"
    hq: np.ndarray  # (3,) forward-difference steps in q = (tau_a, tau_s, g)
    w2: float  # prior_weight ** 2
    ftol: float
    refresh: int
    patience: int


@dataclass(eq=False)
class _State:
    """W problems iterated in lockstep, in unit-box coordinates u = (x - lo) / span.

    One row per valid target; the cost of a problem is
    |f - y|^2 / 2 + w2 |u - u_prior|^2 / 2.
    """

    p: Parameterisation
    y: np.ndarray  # (W, 2) target R, T
    u_prior: np.ndarray  # (W, n) the prior's centre (by default the starting points)
    u_cur: np.ndarray  # (W, n) current (accepted) point
    u_trial: np.ndarray  # (W, n) point the next batch evaluates
    q_cur: np.ndarray  # (W, 3) q = (tau_a, tau_s, g) of u_cur
    f_cur: np.ndarray  # (W, 2) R, T at u_cur
    c_cur: np.ndarray  # (W,) cost at u_cur
    jq: np.ndarray  # (W, 2, 3) dF/dq at u_cur
    mu: np.ndarray  # (W,) Levenberg-Marquardt damping; 0 until the first step
    nu: np.ndarray  # (W,) Nielsen's growth factor of mu after a rejected step
    pred: np.ndarray  # (W,) cost reduction the quadratic model predicts for the pending step
    fresh_point: np.ndarray  # (W,) no evaluated current point yet
    stencil: np.ndarray  # (W,) evaluate a stencil with the next trial
    j_fresh: np.ndarray  # (W,) Jacobian from a stencil at u_cur, no secant update since
    was_fresh: np.ndarray  # (W,) j_fresh when the pending step was computed
    same: np.ndarray  # (W,) the pending trial is the current point (a stencil refresh)
    since_fd: np.ndarray  # (W,) iterations since the last stencil
    status: np.ndarray  # (W,) object: RUNNING until a final status
    iterations: np.ndarray  # (W,) batches the problem took part in
    evaluations: np.ndarray  # (W,) forward evaluations spent on it
    d_hist: np.ndarray  # (W, patience + 1) (R, T) distance of the last batches, newest first
    history: list = field(default_factory=list)  # per batch: dict(active=, evaluations=, wall_s=)

    @property
    def size(self) -> int:
        return self.y.shape[0]

    @property
    def lo(self) -> np.ndarray:
        return self.p.search_lower

    @property
    def span(self) -> np.ndarray:
        return self.p.search_upper - self.p.search_lower


@dataclass(frozen=True, eq=False)
class _Batch:
    """One forward batch: the trial points of the active problems, and stencils where asked."""

    act: np.ndarray  # (A,) indices of the problems in the batch
    q: np.ndarray  # (A, 3) trial points
    f: np.ndarray  # (A, 2) R, T at the trial points
    stencil: np.ndarray  # (A,) a stencil was evaluated at the trial point
    jacobian: np.ndarray  # (S, 2, 3) dF/dq from the S stencils


@dataclass(frozen=True, eq=False)
class _Judgement:
    """A batch's trial points judged against the current points (arrays over the batch)."""

    cost: np.ndarray  # (A,) cost at the trial point
    old_cost: np.ndarray  # (A,) cost at the current point before the batch
    actual: np.ndarray  # (A,) actual cost reduction
    rho: np.ndarray  # (A,) actual over predicted reduction
    first: np.ndarray  # (A,) the start, or the current point again (a stencil refresh)
    accept: np.ndarray  # (A,)


def _start(p: Parameterisation, r, t, valid, x0, prior, settings: _Settings) -> _State:
    """The state before the first batch: every valid problem at its start, a stencil due."""
    idx = np.flatnonzero(valid)
    W = idx.size
    lo, span = p.search_lower, p.search_upper - p.search_lower
    u_start = np.clip((x0[idx] - lo) / span, 0.0, 1.0)
    return _State(
        p=p,
        y=np.column_stack([r[idx], t[idx]]),
        u_prior=np.clip((prior[idx] - lo) / span, 0.0, 1.0),
        u_cur=u_start.copy(),
        u_trial=u_start.copy(),
        q_cur=np.zeros((W, 3)),
        f_cur=np.full((W, 2), np.nan),
        c_cur=np.full(W, np.inf),
        jq=np.zeros((W, 2, 3)),
        mu=np.zeros(W),
        nu=np.full(W, 2.0),
        pred=np.zeros(W),
        fresh_point=np.ones(W, bool),
        stencil=np.ones(W, bool),
        j_fresh=np.zeros(W, bool),
        was_fresh=np.zeros(W, bool),
        same=np.zeros(W, bool),
        since_fd=np.zeros(W, int),
        status=np.full(W, RUNNING, dtype=object),
        iterations=np.zeros(W, int),
        evaluations=np.zeros(W, int),
        d_hist=np.full((W, settings.patience + 1), np.inf),
    )


def _iterate(s: _State, model: ForwardModel, settings: _Settings, progress: Progress) -> None:
    """Batches until every problem has a final status or ``max_iterations`` is reached."""
    for iteration in range(settings.max_iterations + 1):
        act = np.flatnonzero(s.status == RUNNING)
        if act.size == 0:
            break
        batch = _evaluate(s, act, model, settings)
        judged = _judge(s, batch, settings)
        _update_jacobian(s, batch, judged)
        _move(s, batch, judged)
        _check_convergence(s, batch, judged, iteration, settings)
        run = np.flatnonzero(s.status == RUNNING)
        if iteration == settings.max_iterations:
            s.status[run] = MAX_ITERATIONS
        elif run.size:
            _next_step(s, run, settings)
        progress.advance(act.size - int(np.count_nonzero(s.status == RUNNING)))
        _log.debug("iteration %d: %d problems, %d evaluations, %.2f s", iteration, act.size,
                   s.history[-1]["evaluations"], s.history[-1]["wall_s"])


def _evaluate(s: _State, act: np.ndarray, model: ForwardModel, settings: _Settings) -> _Batch:
    """One forward call: the trial points of ``act`` and, where asked, their forward-difference stencils.

    The stencil moves each physical coordinate q_k by ``settings.hq[k]`` (backward
    near g's upper limit) and shares g with its centre, so it packs onto the
    centre's tile.
    """
    q_t = s.p.physical(s.lo + s.span * s.u_trial[act])
    st = s.stencil[act]
    sign = np.where(q_t[st] + settings.hq > _Q_UPPER, -1.0, 1.0)  # backward step near g's upper limit
    h = sign * settings.hq  # (S, 3)
    sten = q_t[st][:, None, :] + h[:, None, :] * np.eye(3)[None]  # (S, 3, 3): point k moves coordinate k
    points = np.concatenate([q_t, sten.reshape(-1, 3)])
    batch_start = time.perf_counter()
    out = model(physical_to_leaf(points, s.p.thickness))
    values = np.column_stack([out.reflectance, out.transmittance])
    f_t = values[: act.size]
    j_new = np.transpose((values[act.size:].reshape(-1, 3, 2) - f_t[st][:, None, :]) / h[:, :, None], (0, 2, 1))
    s.evaluations[act] += 1 + 3 * st
    s.iterations[act] += 1
    s.history.append({"active": int(act.size), "evaluations": int(len(points)),
                      "wall_s": time.perf_counter() - batch_start})
    return _Batch(act, q_t, f_t, st, j_new)


def _judge(s: _State, b: _Batch, settings: _Settings) -> _Judgement:
    """Cost at the trial points, gain ratio rho and acceptance (rho > 1e-4, or a first evaluation)."""
    act = b.act
    u_t = s.u_trial[act]
    c_t = 0.5 * ((b.f - s.y[act]) ** 2).sum(1) + 0.5 * settings.w2 * ((u_t - s.u_prior[act]) ** 2).sum(1)
    first = s.fresh_point[act] | s.same[act]
    actual = s.c_cur[act] - c_t
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(s.pred[act] > 0, actual / s.pred[act], np.where(actual > 0, 1.0, -1.0))
    return _Judgement(c_t, s.c_cur[act], actual, rho, first, first | (rho > 1e-4))


def _update_jacobian(s: _State, b: _Batch, j: _Judgement) -> None:
    """dF/dq: the stencil's where one was evaluated, else Broyden's secant update (accepted or not)."""
    act, st = b.act, b.stencil
    jq_a = s.jq[act]
    secant = ~st & ~j.first
    if secant.any():
        dq = b.q[secant] - s.q_cur[act][secant]
        df = b.f[secant] - s.f_cur[act][secant]
        denom = (dq**2).sum(1)
        ok = denom > 1e-20
        corr = df - np.einsum("kij,kj->ki", jq_a[secant], dq)
        upd = np.einsum("ki,kj->kij", corr, dq) / np.where(ok, denom, 1.0)[:, None, None]
        jq_a[secant] += np.where(ok[:, None, None], upd, 0.0)
    jq_a[st] = b.jacobian
    s.jq[act] = jq_a


def _move(s: _State, b: _Batch, j: _Judgement) -> None:
    """Accepted trial points become current; the damping follows Nielsen's rule."""
    act = b.act
    acc = act[j.accept]
    s.u_cur[acc] = s.u_trial[acc]
    s.q_cur[acc] = b.q[j.accept]
    s.f_cur[acc] = b.f[j.accept]
    s.c_cur[acc] = j.cost[j.accept]
    s.fresh_point[act] = False
    s.same[act] = False
    s.j_fresh[act] = b.stencil & j.accept  # stencil at the (new) current point
    s.since_fd[act] = np.where(b.stencil, 0, s.since_fd[act] + 1)
    factor = np.maximum(1.0 / 3.0, 1.0 - (2.0 * np.clip(j.rho, 0.0, 1.0) - 1.0) ** 3)
    s.mu[act] = np.where(j.accept, s.mu[act] * factor, s.mu[act] * s.nu[act])
    s.nu[act] = np.where(j.accept, 2.0, s.nu[act] * 2.0)


def within_tolerance(values: np.ndarray, targets: np.ndarray, tol: float) -> np.ndarray:
    """(K,) whether max(|R - R_target|, |T - T_target|) <= tol, for (K, 2) values and targets."""
    return np.abs(values - targets).max(axis=1) <= tol


def negligible_gain(before: np.ndarray, after: np.ndarray, tol: float, ftol: float) -> np.ndarray:
    """Whether an (R, T) distance that went from ``before`` to ``after`` gained less than
    max(tol / 10, ftol * after / 10): no progress worth another batch (unitless distances)."""
    return (before - after) < np.maximum(0.1 * tol, 0.1 * ftol * after)


def _check_convergence(s: _State, b: _Batch, j: _Judgement, iteration: int, settings: _Settings) -> None:
    """Final statuses (converged, stationary) and, for the problems still running, whether the
    next trial needs a stencil."""
    act, tol, ftol = b.act, settings.tol, settings.ftol
    done = within_tolerance(s.f_cur[act], s.y[act], tol)
    s.status[act[done]] = CONVERGED
    # "no progress": the step gained (and the model promised) less than a fraction ftol of the
    # cost, or less than tol / 10 of (R, T) distance
    d_old = np.sqrt(2 * np.maximum(j.old_cost, 0))
    gain = d_old - np.sqrt(2 * np.maximum(j.cost, 0))
    promised = s.pred[act]
    small = j.accept & ~j.first & (
        ((j.actual < ftol * j.old_cost) | (gain < 0.1 * tol))
        & ((promised < ftol * j.old_cost) | (promised < 0.1 * tol * d_old))
    )
    # a small gain only ends a problem when its step came from a fresh stencil Jacobian
    s.status[act[small & s.was_fresh[act] & ~done]] = STATIONARY
    # no progress over the last `patience` batches (out-of-reach targets creeping along the boundary)
    d_now = np.sqrt(2 * np.maximum(s.c_cur[act], 0))
    s.d_hist[act] = np.roll(s.d_hist[act], 1, axis=1)
    s.d_hist[act, 0] = d_now
    if iteration >= settings.patience:
        behind = s.d_hist[act, settings.patience]
        creeping = negligible_gain(behind, d_now, tol, ftol)
        s.status[act[creeping & ~done & (s.status[act] == RUNNING)]] = STATIONARY
    if settings.jacobian == "fd":
        s.stencil[act] = True
    else:
        # a stencil after a rejected or poor secant step, before judging a small gain, and every `refresh`
        poor = ~b.stencil & ~j.first & (~j.accept | (j.rho < 0.25))
        s.stencil[act] = poor | (small & ~s.j_fresh[act]) | (s.since_fd[act] >= settings.refresh)


def _next_step(s: _State, run: np.ndarray, settings: _Settings) -> None:
    """The next trial points of the problems ``run``: a damped, bounded Gauss-Newton step in u.

    A problem with no step left (pinned at the bounds) is stationary if its
    Jacobian is fresh; otherwise it evaluates a stencil at its current point.
    """
    n = s.p.size
    first_mu = s.mu[run] == 0
    x_run = s.lo + s.span * s.u_cur[run]
    ju = np.einsum("kiq,kqj->kij", s.jq[run], s.p.physical_jacobian(x_run) * s.span)  # (R, 2, n)
    resid = s.f_cur[run] - s.y[run]
    grad = np.einsum("kij,ki->kj", ju, resid) + settings.w2 * (s.u_cur[run] - s.u_prior[run])
    hess = np.einsum("kij,kil->kjl", ju, ju) + settings.w2 * np.eye(n)
    diag_max = np.einsum("kjj->kj", hess).max(1)
    s.mu[run] = np.where(first_mu, 1e-3 * diag_max, s.mu[run])
    du = _bounded_step(hess, grad, s.mu[run], s.u_cur[run])
    new_u = np.clip(s.u_cur[run] + du, 0.0, 1.0)
    du = new_u - s.u_cur[run]
    s.pred[run] = -(np.einsum("kj,kj->k", grad, du) + 0.5 * np.einsum("kj,kjl,kl->k", du, hess, du))
    s.u_trial[run] = new_u
    tiny = np.abs(du).max(1) < 1e-9
    s.status[run[tiny & s.j_fresh[run]]] = STATIONARY
    refresh_here = run[tiny & ~s.j_fresh[run]]
    s.stencil[refresh_here] = True
    s.same[refresh_here] = True
    s.u_trial[refresh_here] = s.u_cur[refresh_here]
    s.was_fresh = s.j_fresh.copy()


def _finish(s: _State, counting: CountingModel, r_all, t_all, valid, x0_all, wall_s: float) -> InversionResult:
    """The result over all W_all targets: the state's rows where valid, NaN and ``skipped`` elsewhere."""
    return result_over_targets(s.p, valid, x0_all, s.lo + s.span * s.u_cur, s.f_cur, r_all, t_all, s.status,
                               s.iterations, s.evaluations, counting, wall_s, s.history)


def result_over_targets(p: Parameterisation, valid, x0_all, x, values, r_all, t_all, status, iterations, evaluations,
                        counting: CountingModel, wall_s: float, history, surrogate_evaluations: int = 0
                        ) -> InversionResult:
    """An :class:`InversionResult` over all W_all targets from the rows of the V valid ones.

    Parameters
    ----------
    p : Parameterisation
    valid : ndarray of bool, shape (W_all,)
        The targets that were fitted; the others get NaN and ``skipped``.
    x0_all : ndarray, shape (W_all, n)
        Starting points.
    x : ndarray, shape (V, n)
        Fitted parameters, in the parameterisation's units.
    values : ndarray, shape (V, 2)
        The model's R and T at ``x`` (unitless).
    r_all, t_all : ndarray, shape (W_all,)
        Targets.
    status, iterations, evaluations : ndarray, shape (V,)
    counting : CountingModel
        The model whose calls, evaluations and renders are the totals.
    wall_s : float
        Wall time, s.
    history : sequence of dict
        Per model call: active, evaluations, wall_s.
    surrogate_evaluations : int

    Returns
    -------
    InversionResult
    """
    W_all = r_all.size
    idx = np.flatnonzero(valid)
    x_all = np.full((W_all, p.size), np.nan)
    fit = np.full((W_all, 2), np.nan)
    status_all = np.full(W_all, SKIPPED, dtype=object)
    iterations_all = np.zeros(W_all, int)
    evaluations_all = np.zeros(W_all, int)
    x_all[idx], fit[idx], status_all[idx] = x, values, status
    iterations_all[idx], evaluations_all[idx] = iterations, evaluations
    return InversionResult(
        parameterisation=p,
        x=x_all,
        x0=x0_all,
        reflectance=fit[:, 0],
        transmittance=fit[:, 1],
        target_reflectance=r_all,
        target_transmittance=t_all,
        status=status_all.astype(str),
        iterations=iterations_all,
        evaluations=evaluations_all,
        forward_calls=counting.calls,
        total_evaluations=counting.evaluations,
        renders=counting.render_count,
        rendered=counting.rendered,
        wall_s=wall_s,
        scattering=counting.scattering,
        history=tuple(history),
        surrogate_evaluations=surrogate_evaluations,
    )


#: Upper limits of q = (tau_a, tau_s, g): forward differences step backward near g's.
_Q_UPPER = np.array([np.inf, np.inf, MAX_G])


def starting_points(start, p: Parameterisation, r, t, valid, name: str = "start") -> np.ndarray:
    """(W, n) points inside the search box (NaN rows for skipped targets), from :func:`invert`'s ``start``.

    Parameters
    ----------
    start : None, array_like of shape (n,) or (W, n), or callable
        None (the parameterisation's ``default_start``), points, or ``start(R, T) -> (W, n)``.
    p : Parameterisation
    r, t : ndarray, shape (W,)
        Targets (R, T factors, dimensionless); ``start`` is called on the valid ones.
    valid : ndarray of bool, shape (W,)
    name : str
        What the points are, for error messages ("start", "prior").

    Returns
    -------
    ndarray, shape (W, n)
        In the parameterisation's units, clipped to its search box.
    """
    W = r.size
    if start is None:
        x0 = np.tile(p.default_start, (W, 1))
    elif callable(start):
        x0 = np.full((W, p.size), np.nan)
        if valid.any():
            x0[valid] = np.asarray(start(r[valid], t[valid]), dtype=float).reshape(-1, p.size)
    else:
        x0 = np.asarray(start, dtype=float)
        x0 = np.tile(x0, (W, 1)) if x0.shape == (p.size,) else x0
        if x0.shape != (W, p.size):
            raise ValueError(f"{name} must have shape ({p.size},) or ({W}, {p.size}), got {x0.shape}")
    x0 = x0.copy()
    bad = valid & ~np.isfinite(x0).all(axis=1)
    if bad.any():
        raise ValueError(f"{name} point {int(np.flatnonzero(bad)[0])} is not finite")
    x0[valid] = p.clip(x0[valid])
    return x0


def _bounded_step(hess, grad, mu, u) -> np.ndarray:
    """Damped Gauss-Newton steps, variables at a bound that the step pushes outward held fixed.

    Parameters
    ----------
    hess : ndarray, shape (k, n, n)
        Gauss-Newton Hessians J^T J + w2 I in the unit box.
    grad : ndarray, shape (k, n)
        Gradients of the cost.
    mu : ndarray, shape (k,)
        Levenberg-Marquardt damping.
    u : ndarray, shape (k, n)
        Current points in the unit box [0, 1]^n.

    Returns
    -------
    ndarray, shape (k, n)
        Steps du solving (hess + mu I) du = -grad on the free variables (an
        active set: a variable at a bound whose step points outward is fixed
        at 0, and the solve repeated).
    """
    k, n = grad.shape
    eye = np.eye(n)
    m = hess + mu[:, None, None] * eye
    free = np.ones((k, n), bool)
    for _ in range(n + 1):
        both = free[:, :, None] & free[:, None, :]
        mf = np.where(both, m, 0.0) + np.where(free, 0.0, 1.0)[:, :, None] * eye
        du = np.linalg.solve(mf, np.where(free, -grad, 0.0)[..., None])[..., 0]
        out = free & (((u <= 1e-12) & (du < 0)) | ((u >= 1 - 1e-12) & (du > 0)))
        if not out.any():
            break
        free &= ~out
    return np.where(free, du, 0.0)


# --------------------------------------------------------------------------- rendered grid start

#: Optical depths of the default start grid (dense near 0, where R and T change fastest).
GRID_DEPTHS = np.array([0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0])
#: Asymmetries of the default start grid.
GRID_G = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, MAX_G])
#: Offset of the logarithms in :meth:`RenderedGrid.nearest`.
GRID_LOG_OFFSET = 1e-3
#: Absolute (R, T) distance window of :meth:`RenderedGrid.nearest`.
GRID_WINDOW = 0.02


@dataclass(frozen=True, eq=False)
class RenderedGrid:
    """A coarse grid of real renders over q = (tau_a, tau_s, g): a global starting point.

    ``grid(R, T)`` returns, for each target, the grid point whose rendered (R, T)
    lies nearest, written in the grid's parameterisation.  One forward call for
    the whole grid (:data:`GRID_DEPTHS` x :data:`GRID_DEPTHS` x :data:`GRID_G`
    by default, cached like any render) guards the local optimiser against the
    local minima of the far-from-linear single-scattering map.
    """

    parameterisation: Parameterisation
    x: np.ndarray  # (K, n) grid points in the parameterisation
    reflectance: np.ndarray  # (K,) model R at x
    transmittance: np.ndarray  # (K,) model T at x
    renders: tuple = field(default=())  # the grid's render records

    @classmethod
    def build(cls, parameterisation: Parameterisation | str = "hyperblend", *, model: ForwardModel | None = None,
              scattering: str = "single", depths=GRID_DEPTHS, g=GRID_G, **model_kwargs) -> "RenderedGrid":
        """Render the grid depths x depths x g (inside HyperBlend's reach for ``hyperblend``).

        Parameters
        ----------
        parameterisation : {"hyperblend", "physical"} or Parameterisation
            The coordinates the grid points are written in.
        model : callable, optional
            Forward model; default ``make_model(scattering, **model_kwargs)``, closed on return.
        scattering : {"single", "multiple"}
            Scattering model of the default ``model``.
        depths : array_like
            Optical depths tau_a and tau_s (dimensionless) of the grid.
        g : array_like
            Henyey-Greenstein asymmetries of the grid.
        **model_kwargs
            Keywords of :func:`make_model`.

        Returns
        -------
        RenderedGrid
        """
        p = get_parameterisation(parameterisation)
        ta, ts, gg = (a.reshape(-1) for a in np.meshgrid(depths, depths, g, indexing="ij"))
        q = np.column_stack([ta, ts, gg])
        x = p.from_physical(q[in_reach(p, q)])
        if model is None:
            with make_model(scattering, **model_kwargs) as own:
                out = own(p.to_leaf(x))
        else:
            out = model(p.to_leaf(x))
        return cls(p, x, np.asarray(out.reflectance), np.asarray(out.transmittance), tuple(getattr(out, "renders", ())))

    @property
    def _log_r(self) -> np.ndarray:
        return np.log(np.clip(self.reflectance, 0.0, None) + GRID_LOG_OFFSET)

    @property
    def _log_t(self) -> np.ndarray:
        return np.log(np.clip(self.transmittance, 0.0, None) + GRID_LOG_OFFSET)

    def nearest(self, reflectance, transmittance) -> np.ndarray:
        """(W,) index of the grid point nearest each target (R, T factors, dimensionless).

        Among the grid points within :data:`GRID_WINDOW` of the smallest
        absolute (R, T) distance, the one nearest in log(R + 1e-3), log(T + 1e-3).
        The logarithm keeps R = 0.002 from being paired with a leaf of R = 0 (a
        wrong basin for the optimiser); the window keeps an unreachable target
        next to the part of the reachable set closest to it.
        """
        r = np.asarray(reflectance, dtype=float).reshape(-1)
        t = np.asarray(transmittance, dtype=float).reshape(-1)
        out = np.empty(r.size, dtype=int)
        eps = GRID_LOG_OFFSET
        log_r, log_t = self._log_r, self._log_t
        chunk = max(1, 2_000_000 // max(1, self.x.shape[0]))
        for s in range(0, r.size, chunk):
            rs, ts = r[s:s + chunk, None], t[s:s + chunk, None]
            absolute = np.hypot(rs - self.reflectance, ts - self.transmittance)
            near = absolute <= absolute.min(axis=1, keepdims=True) + GRID_WINDOW
            d = (np.log(rs + eps) - log_r) ** 2 + (np.log(ts + eps) - log_t) ** 2
            out[s:s + chunk] = np.argmin(np.where(near, d, np.inf), axis=1)
        return out

    def __call__(self, reflectance, transmittance) -> np.ndarray:
        """(W, n) the nearest grid point of each target, a starting point for :func:`invert`."""
        return self.x[self.nearest(reflectance, transmittance)]


def in_reach(p: Parameterisation, q: np.ndarray) -> np.ndarray:
    """(N,) whether the parameterisation can express each q = (tau_a, tau_s, g) of the (N, 3) array."""
    if isinstance(p, HyperBlendParameterisation):
        return q[:, 0] + q[:, 1] <= MAX_DEPTH + 1e-12
    return np.ones(q.shape[0], bool)


def into_reach(p: Parameterisation, q: np.ndarray) -> np.ndarray:
    """q with tau_a and tau_s scaled down onto the edge of :func:`in_reach` where p cannot express it
    (HyperBlend's tau_a + tau_s <= 6); q itself where every row is in reach."""
    over = ~in_reach(p, q)
    if over.any():
        q = q.copy()
        q[over, :2] *= MAX_DEPTH / q[over, :2].sum(axis=1, keepdims=True)
    return q


# --------------------------------------------------------------------------- starting guess


@dataclass(frozen=True, eq=False)
class StartingGuess:
    """Polynomials in absorption a = 1 - (R + T), one per parameter (the paper's Figure 3).

    ``coefficients[j]`` are for ``numpy.polyval`` (highest power first).
    Called as ``guess(R, T)`` it is a ``start`` for :func:`invert`.
    """

    parameterisation: Parameterisation
    coefficients: np.ndarray  # (n, degree + 1)
    absorption: np.ndarray | None = None  # (K,) synthetic targets' absorption 1 - (r + t)
    samples: np.ndarray | None = None  # (K, n) parameters fitted to r = t = (1 - a) / 2
    sample_fit: InversionResult | None = None

    def at_absorption(self, a) -> np.ndarray:
        """(W, n) parameters at absorptions ``a`` (dimensionless, clipped to [0, 1]), clipped to the search box."""
        a = np.clip(np.asarray(a, dtype=float).reshape(-1), 0.0, 1.0)
        x = np.column_stack([np.polyval(c, a) for c in self.coefficients])
        return self.parameterisation.clip(x)

    def __call__(self, reflectance, transmittance) -> np.ndarray:
        """(W, n) starting points for targets R, T (dimensionless factors)."""
        r = np.asarray(reflectance, dtype=float).reshape(-1)
        t = np.asarray(transmittance, dtype=float).reshape(-1)
        return self.at_absorption(1.0 - (r + t))


def starting_guess_targets(absorptions=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The synthetic targets r = t = (1 - a) / 2 of the starting-guess polynomials.

    Parameters
    ----------
    absorptions : array_like, optional
        Absorptions a in [0, 1] (dimensionless); default 0, 0.05, ..., 1.

    Returns
    -------
    a, r, t : ndarray
        Absorptions and the target R and T.
    """
    a = np.linspace(0.0, 1.0, 21) if absorptions is None else np.asarray(absorptions, dtype=float).reshape(-1)
    if (a < 0).any() or (a > 1).any():
        raise ValueError("absorptions must lie in [0, 1]")
    rt = (1.0 - a) / 2.0
    return a, rt, rt.copy()


def polynomials_from_fit(parameterisation, absorptions, fit: InversionResult, degree: int = 3) -> StartingGuess:
    """A polynomial of ``degree`` in absorption through each parameter of a fit of the synthetic targets.

    Parameters
    ----------
    parameterisation : {"hyperblend", "physical"} or Parameterisation
    absorptions : array_like, shape (K,)
        Absorptions of the synthetic targets (:func:`starting_guess_targets`).
    fit : InversionResult
        Their fit.
    degree : int
        Polynomial degree.

    Returns
    -------
    StartingGuess
    """
    p = get_parameterisation(parameterisation)
    a = np.asarray(absorptions, dtype=float)
    coefficients = np.array([np.polyfit(a, fit.x[:, j], degree) for j in range(p.size)])
    return StartingGuess(p, coefficients, a, fit.x.copy(), fit)


def fit_starting_guess(
    parameterisation: Parameterisation | str = "hyperblend",
    *,
    absorptions=None,
    degree: int = 3,
    start=None,
    **invert_kwargs,
) -> StartingGuess:
    """Fit synthetic targets r = t = (1 - a) / 2 for a in [0, 1]; a polynomial per parameter.

    Unreachable targets (single scattering cannot reach r = t > 0.1) contribute
    their closest reachable fit, as in any other inversion.

    Parameters
    ----------
    parameterisation : {"hyperblend", "physical"} or Parameterisation
    absorptions : array_like, optional
        Absorptions of the synthetic targets (:func:`starting_guess_targets`).
    degree : int
        Polynomial degree.
    start : optional
        Starting points of the fit (see :func:`invert`).
    **invert_kwargs
        Keywords of :func:`invert` (model, scattering, tol, ...).

    Returns
    -------
    StartingGuess
        With the fit of the synthetic targets as ``sample_fit``.
    """
    p = get_parameterisation(parameterisation)
    a, r, t = starting_guess_targets(absorptions)
    fit = invert(r, t, p, start=start, **invert_kwargs)
    return polynomials_from_fit(p, a, fit, degree)
