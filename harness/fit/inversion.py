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
ReflectanceTransmittance``; :func:`make_model` builds the POV-Ray one for a
scattering model ("single" today; "multiple" once :func:`harness.render.forward.forward`
accepts ``scattering=``).  :class:`CountingModel` counts calls, evaluations and
renders.  :func:`closed_form_model` is the exact single-scattering solution (no
renders), for optimiser logic and evaluation counts only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from harness.render import forward as forward_module
from harness.model.hyperblend import (
    MAX_G,
    PHYSICAL_SCALE,
    Parameterisation,
    parameterisation as get_parameterisation,
    physical_to_leaf,
)
from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance
from harness.scene.batch import MediaQuality
from harness.physics.single_scattering import slab_single_scattering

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
    ``backend`` if given; else, for a named ``scheduler`` (or
    ``$POVLEAF_SCHEDULER``; "local" starts a LocalCluster), a backend opened on
    the first call and closed by :meth:`close` or on leaving ``with model:``;
    else an in-process pool of ``RENDERS_PER_WORKER * workers`` POV-Ray
    processes (nothing to start or close).  ``detector``: "nadir" (HyperBlend's
    cameras, the default) or "hemispherical" (an integrating sphere, as the
    ANGERS measurements; multiple scattering only), passed to forward.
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
        self.detector = detector
        self._kwargs = {"scattering": scattering, "detector": detector}

    def _backend(self):
        if self.backend is not None:
            return self.backend
        if self._opened is None:
            from harness.render import backend as backends

            self._opened = backends.get_backend(self.scheduler, self.workers, cluster=False)
        return self._opened

    def __call__(self, params: LeafParams) -> ReflectanceTransmittance:
        kwargs = dict(self._kwargs, backend=self._backend())
        return forward_module.forward(
            params, self.quality, cache=self.cache, workers=self.workers, timeout_s=self.timeout_s, **kwargs
        )

    def close(self) -> None:
        """Close the backend this model opened (not one it was given)."""
        if self._opened is not None:
            self._opened.close()
            self._opened = None

    def __enter__(self) -> "RenderModel":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return f"RenderModel(scattering={self.scattering!r}, detector={self.detector!r}, quality={self.quality})"


def make_model(scattering: str = "single", quality: MediaQuality | None = None, **kwargs) -> RenderModel:
    """The POV-Ray forward model of ``scattering`` ("single" or "multiple"); kwargs go to forward."""
    return RenderModel(scattering, quality, **kwargs)


def closed_form_model(params: LeafParams) -> ReflectanceTransmittance:
    """Exact single scattering (no renders): for optimiser tests and evaluation counts."""
    return slab_single_scattering(params)


class CountingModel:
    """Wraps a model; counts forward calls, evaluations, renders and wall time."""

    def __init__(self, model: ForwardModel):
        self.model = model
        self.calls = 0
        self.evaluations = 0
        self.renders: list = []
        self.wall_s = 0.0
        self.batch_sizes: list[int] = []
        self.transport_renders = 0  # successive-orders renders (forward(..., scattering="multiple"))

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
        return getattr(self.model, "scattering", "custom")


# --------------------------------------------------------------------------- targets


def check_targets(reflectance, transmittance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, T, valid): float arrays; NaN pairs are not valid; raises TargetError for impossible pairs."""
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

    Arrays have one row per target; NaN where the target was skipped.
    """

    parameterisation: Parameterisation
    x: np.ndarray  # (W, n) fitted parameters
    x0: np.ndarray  # (W, n) starting points
    reflectance: np.ndarray  # (W,) rendered R at x
    transmittance: np.ndarray  # (W,) rendered T at x
    target_reflectance: np.ndarray
    target_transmittance: np.ndarray
    status: np.ndarray  # (W,) str
    iterations: np.ndarray  # (W,) batches the problem took part in
    evaluations: np.ndarray  # (W,) forward evaluations spent on the problem
    forward_calls: int
    total_evaluations: int
    renders: int  # POV-Ray renders requested (cached ones included; multiple-scattering transport renders too)
    rendered: int  # first-order batch renders actually rendered (not from the cache)
    wall_s: float
    scattering: str = "custom"
    history: tuple = field(default=())  # per batch: dict(active=, evaluations=, wall_s=)

    @property
    def error_r(self) -> np.ndarray:
        return self.reflectance - self.target_reflectance

    @property
    def error_t(self) -> np.ndarray:
        return self.transmittance - self.target_transmittance

    @property
    def distance(self) -> np.ndarray:
        """Euclidean (R, T) distance of the fit from its target."""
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
        return (float(np.sqrt(np.nanmean(self.error_r[ok] ** 2))), float(np.sqrt(np.nanmean(self.error_t[ok] ** 2))))

    def counts(self) -> dict[str, int]:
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
    quality: MediaQuality | None = None,
    cache=None,
    workers: int | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> InversionResult:
    """Fit leaf parameters to W targets (R, T) at once; one forward batch per iteration.

    Parameters
    ----------
    reflectance, transmittance : (W,) targets; NaN pairs are skipped; R, T >= 0, R + T <= 1.
    parameterisation : "hyperblend", "physical" or a :class:`Parameterisation`.
    model : forward model; default ``make_model(scattering, quality, cache=, workers=)``.
    scattering : "single" or "multiple" (used when ``model`` is not given).
    start : starting points: None (the parameterisation's ``default_start``), an
        (n,) or (W, n) array, or a callable ``start(R, T) -> (W, n)`` such as a
        :class:`StartingGuess` or :class:`harness.fit.surfaces.ParameterTable`.
    tol : a problem converges when max(|R - R_m|, |T - T_m|) <= tol.
    max_iterations : largest number of batches per problem after the first.
    jacobian : "broyden" (secant updates, stencil when needed) or "fd" (stencil every step).
    step : forward-difference step, a fraction of each physical coordinate's scale (6, 6, 1).
    prior_weight : weight of |u - u0| (unit box) in the cost; picks a point of the degenerate solution set.
    ftol : a step with a fresh Jacobian that lowers the cost by less than this fraction ends the problem.
    refresh : broyden mode: fresh stencil at least every this many iterations.
    patience : a problem whose (R, T) distance fell by less than max(tol / 10, ftol * distance)
        over this many batches is stationary.
    progress : called as ``progress(iteration, active_problems, evaluations_in_batch)``.
    """
    p = get_parameterisation(parameterisation)
    if jacobian not in ("broyden", "fd"):
        raise ValueError(f"jacobian must be 'broyden' or 'fd', got {jacobian!r}")
    r_all, t_all, valid = check_targets(reflectance, transmittance)
    counting = CountingModel(model if model is not None else make_model(scattering, quality, cache=cache, workers=workers))
    W_all, n = r_all.size, p.size
    x0_all = _starting_points(start, p, r_all, t_all, valid)

    lo, hi = p.search_lower, p.search_upper
    span = hi - lo
    idx = np.flatnonzero(valid)
    W = idx.size
    y = np.column_stack([r_all[idx], t_all[idx]])
    u_prior = np.clip((x0_all[idx] - lo) / span, 0.0, 1.0)
    w2 = prior_weight**2
    hq = step * PHYSICAL_SCALE
    q_upper = np.array([np.inf, np.inf, MAX_G])

    u_cur = u_prior.copy()
    u_trial = u_prior.copy()
    q_cur = np.zeros((W, 3))
    f_cur = np.full((W, 2), np.nan)
    c_cur = np.full(W, np.inf)
    jq = np.zeros((W, 2, 3))  # dF/dq
    mu = np.zeros(W)
    nu = np.full(W, 2.0)
    pred = np.zeros(W)
    fresh_point = np.ones(W, bool)  # no evaluated current point yet
    stencil = np.ones(W, bool)  # evaluate a stencil with the next trial
    j_fresh = np.zeros(W, bool)  # Jacobian from a stencil at the current point, no secant updates since
    since_fd = np.zeros(W, int)
    status = np.full(W, RUNNING, dtype=object)
    iterations = np.zeros(W, int)
    evaluations = np.zeros(W, int)
    d_hist = np.full((W, patience + 1), np.inf)  # (R, T) distance of the last batches, newest first
    same = np.zeros(W, bool)  # the pending trial is the current point (a stencil refresh)
    was_fresh = np.zeros(W, bool)  # j_fresh when the pending trial step was computed
    history = []
    start_time = time.perf_counter()

    for iteration in range(max_iterations + 1):
        act = np.flatnonzero(status == RUNNING)
        if act.size == 0:
            break
        # ---- one batch: trial points, and stencils where asked
        q_t = p.physical(lo + span * u_trial[act])
        st = stencil[act]
        sign = np.where(q_t[st] + hq > q_upper, -1.0, 1.0)  # backward step near g's upper limit
        h = sign * hq  # (S, 3)
        sten = q_t[st][:, None, :] + h[:, None, :] * np.eye(3)[None]  # (S, 3, 3): point k moves coordinate k
        points = np.concatenate([q_t, sten.reshape(-1, 3)])
        batch_start = time.perf_counter()
        out = counting(physical_to_leaf(points, p.thickness))
        values = np.column_stack([out.reflectance, out.transmittance])
        f_t = values[: act.size]
        j_new = np.transpose((values[act.size:].reshape(-1, 3, 2) - f_t[st][:, None, :]) / h[:, :, None], (0, 2, 1))
        evaluations[act] += 1 + 3 * st
        iterations[act] += 1
        history.append({"active": int(act.size), "evaluations": int(len(points)), "wall_s": time.perf_counter() - batch_start})
        if progress is not None:
            progress(iteration, int(act.size), int(len(points)))

        # ---- accept or reject
        u_t = u_trial[act]
        c_t = 0.5 * ((f_t - y[act]) ** 2).sum(1) + 0.5 * w2 * ((u_t - u_prior[act]) ** 2).sum(1)
        first = fresh_point[act] | same[act]  # start, or the current point again (a stencil refresh)
        actual = c_cur[act] - c_t
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(pred[act] > 0, actual / pred[act], np.where(actual > 0, 1.0, -1.0))
        accept = first | (rho > 1e-4)

        # ---- Jacobian: stencil where evaluated, else Broyden's secant update (accepted or not)
        jq_a = jq[act]
        secant = ~st & ~first
        if secant.any():
            dq = q_t[secant] - q_cur[act][secant]
            df = f_t[secant] - f_cur[act][secant]
            denom = (dq**2).sum(1)
            ok = denom > 1e-20
            corr = df - np.einsum("kij,kj->ki", jq_a[secant], dq)
            upd = np.einsum("ki,kj->kij", corr, dq) / np.where(ok, denom, 1.0)[:, None, None]
            jq_a[secant] += np.where(ok[:, None, None], upd, 0.0)
        jq_a[st] = j_new
        jq[act] = jq_a

        old_cost = c_cur[act]
        acc = act[accept]
        u_cur[acc] = u_trial[acc]
        q_cur[acc] = q_t[accept]
        f_cur[acc] = f_t[accept]
        c_cur[acc] = c_t[accept]
        fresh_point[act] = False
        same[act] = False
        j_fresh[act] = st & accept  # stencil at the (new) current point
        since_fd[act] = np.where(st, 0, since_fd[act] + 1)

        # ---- damping (Nielsen)
        factor = np.maximum(1.0 / 3.0, 1.0 - (2.0 * np.clip(rho, 0.0, 1.0) - 1.0) ** 3)
        mu[act] = np.where(accept, mu[act] * factor, mu[act] * nu[act])
        nu[act] = np.where(accept, 2.0, nu[act] * 2.0)

        # ---- convergence
        err = np.abs(f_cur[act] - y[act]).max(1)
        done = err <= tol
        status[act[done]] = CONVERGED
        # "no progress": the step gained (and the model promised) less than a fraction ftol of the
        # cost, or less than tol / 10 of (R, T) distance
        d_old = np.sqrt(2 * np.maximum(old_cost, 0))
        gain = d_old - np.sqrt(2 * np.maximum(c_t, 0))
        promised = pred[act]
        small = accept & ~first & (
            ((actual < ftol * old_cost) | (gain < 0.1 * tol))
            & ((promised < ftol * old_cost) | (promised < 0.1 * tol * d_old))
        )
        # a small gain only ends a problem when its step came from a fresh stencil Jacobian
        status[act[small & was_fresh[act] & ~done]] = STATIONARY
        # no progress over the last `patience` batches (out-of-reach targets creeping along the boundary)
        d_now = np.sqrt(2 * np.maximum(c_cur[act], 0))
        d_hist[act] = np.roll(d_hist[act], 1, axis=1)
        d_hist[act, 0] = d_now
        if iteration >= patience:
            behind = d_hist[act, patience]
            creeping = (behind - d_now) < np.maximum(0.1 * tol, 0.1 * ftol * d_now)
            status[act[creeping & ~done & (status[act] == RUNNING)]] = STATIONARY
        if jacobian == "fd":
            stencil[act] = True
        else:
            # a stencil after a rejected or poor secant step, before judging a small gain, and every `refresh`
            poor = ~st & ~first & (~accept | (rho < 0.25))
            stencil[act] = poor | (small & ~j_fresh[act]) | (since_fd[act] >= refresh)

        # ---- next trial step for the problems still running
        run = np.flatnonzero(status == RUNNING)
        if iteration == max_iterations:
            status[run] = MAX_ITERATIONS
            break
        if run.size == 0:
            continue
        first_mu = mu[run] == 0
        x_run = lo + span * u_cur[run]
        ju = np.einsum("kiq,kqj->kij", jq[run], p.physical_jacobian(x_run) * span)  # (R, 2, n)
        resid = f_cur[run] - y[run]
        grad = np.einsum("kij,ki->kj", ju, resid) + w2 * (u_cur[run] - u_prior[run])
        hess = np.einsum("kij,kil->kjl", ju, ju) + w2 * np.eye(n)
        diag_max = np.einsum("kjj->kj", hess).max(1)
        mu[run] = np.where(first_mu, 1e-3 * diag_max, mu[run])
        du = _bounded_step(hess, grad, mu[run], u_cur[run])
        new_u = np.clip(u_cur[run] + du, 0.0, 1.0)
        du = new_u - u_cur[run]
        pred[run] = -(np.einsum("kj,kj->k", grad, du) + 0.5 * np.einsum("kj,kjl,kl->k", du, hess, du))
        u_trial[run] = new_u
        # no step left (e.g. pinned at the bounds): stationary if the Jacobian is fresh, else refresh it
        tiny = np.abs(du).max(1) < 1e-9
        status[run[tiny & j_fresh[run]]] = STATIONARY
        refresh_here = run[tiny & ~j_fresh[run]]
        stencil[refresh_here] = True
        same[refresh_here] = True
        u_trial[refresh_here] = u_cur[refresh_here]
        was_fresh = j_fresh.copy()

    # ---- assemble
    x = np.full((W_all, n), np.nan)
    fit_r = np.full(W_all, np.nan)
    fit_t = np.full(W_all, np.nan)
    status_all = np.full(W_all, SKIPPED, dtype=object)
    iters_all = np.zeros(W_all, int)
    evals_all = np.zeros(W_all, int)
    x[idx] = lo + span * u_cur
    fit_r[idx], fit_t[idx] = f_cur[:, 0], f_cur[:, 1]
    status_all[idx] = status
    iters_all[idx] = iterations
    evals_all[idx] = evaluations
    return InversionResult(
        parameterisation=p,
        x=x,
        x0=x0_all,
        reflectance=fit_r,
        transmittance=fit_t,
        target_reflectance=r_all,
        target_transmittance=t_all,
        status=status_all.astype(str),
        iterations=iters_all,
        evaluations=evals_all,
        forward_calls=counting.calls,
        total_evaluations=counting.evaluations,
        renders=counting.render_count,
        rendered=counting.rendered,
        wall_s=time.perf_counter() - start_time,
        scattering=counting.scattering,
        history=tuple(history),
    )


def _starting_points(start, p: Parameterisation, r, t, valid) -> np.ndarray:
    """(W, n) starting points inside the search box (NaN rows for skipped targets)."""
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
            raise ValueError(f"start must have shape ({p.size},) or ({W}, {p.size}), got {x0.shape}")
    x0 = x0.copy()
    bad = valid & ~np.isfinite(x0).all(axis=1)
    if bad.any():
        raise ValueError(f"starting point {int(np.flatnonzero(bad)[0])} is not finite")
    x0[valid] = p.clip(x0[valid])
    return x0


def _bounded_step(hess, grad, mu, u) -> np.ndarray:
    """Damped Gauss-Newton steps, variables at a bound that the step pushes outward held fixed."""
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
    lies nearest, written in the grid's parameterisation.  One batch render
    (about 3,000 leaves, cached like any render) guards the local optimiser
    against the local minima of the far-from-linear single-scattering map.
    """

    parameterisation: Parameterisation
    x: np.ndarray  # (K, n)
    reflectance: np.ndarray  # (K,)
    transmittance: np.ndarray  # (K,)
    renders: tuple = field(default=())

    @classmethod
    def build(cls, parameterisation: Parameterisation | str = "hyperblend", *, model: ForwardModel | None = None,
              scattering: str = "single", depths=GRID_DEPTHS, g=GRID_G, **model_kwargs) -> "RenderedGrid":
        """Render the grid depths x depths x g (inside HyperBlend's reach for ``hyperblend``)."""
        p = get_parameterisation(parameterisation)
        model = model if model is not None else make_model(scattering, **model_kwargs)
        ta, ts, gg = (a.reshape(-1) for a in np.meshgrid(depths, depths, g, indexing="ij"))
        q = np.column_stack([ta, ts, gg])
        x = p.from_physical(q[_in_reach(p, q)])
        out = model(p.to_leaf(x))
        return cls(p, x, np.asarray(out.reflectance), np.asarray(out.transmittance), tuple(getattr(out, "renders", ())))

    @property
    def _log_r(self) -> np.ndarray:
        return np.log(np.clip(self.reflectance, 0.0, None) + GRID_LOG_OFFSET)

    @property
    def _log_t(self) -> np.ndarray:
        return np.log(np.clip(self.transmittance, 0.0, None) + GRID_LOG_OFFSET)

    def nearest(self, reflectance, transmittance) -> np.ndarray:
        """(W,) index of the grid point nearest each target.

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
        return self.x[self.nearest(reflectance, transmittance)]


def _in_reach(p: Parameterisation, q: np.ndarray) -> np.ndarray:
    """Grid points the parameterisation can express."""
    from harness.model.hyperblend import MAX_DEPTH, HyperBlendParameterisation

    if isinstance(p, HyperBlendParameterisation):
        return q[:, 0] + q[:, 1] <= MAX_DEPTH + 1e-12
    return np.ones(q.shape[0], bool)


# --------------------------------------------------------------------------- starting guess


@dataclass(frozen=True, eq=False)
class StartingGuess:
    """Polynomials in absorption a = 1 - (R + T), one per parameter (the paper's Figure 3).

    ``coefficients[j]`` are for ``numpy.polyval`` (highest power first).
    """

    parameterisation: Parameterisation
    coefficients: np.ndarray  # (n, degree + 1)
    absorption: np.ndarray | None = None  # (K,) synthetic targets' absorption
    samples: np.ndarray | None = None  # (K, n) parameters fitted to r = t = (1 - a) / 2
    sample_fit: InversionResult | None = None

    def at_absorption(self, a) -> np.ndarray:
        a = np.clip(np.asarray(a, dtype=float).reshape(-1), 0.0, 1.0)
        x = np.column_stack([np.polyval(c, a) for c in self.coefficients])
        return self.parameterisation.clip(x)

    def __call__(self, reflectance, transmittance) -> np.ndarray:
        r = np.asarray(reflectance, dtype=float).reshape(-1)
        t = np.asarray(transmittance, dtype=float).reshape(-1)
        return self.at_absorption(1.0 - (r + t))


def starting_guess_targets(absorptions=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a, r, t): the synthetic targets r = t = (1 - a) / 2; default a = 0, 0.05, ..., 1."""
    a = np.linspace(0.0, 1.0, 21) if absorptions is None else np.asarray(absorptions, dtype=float).reshape(-1)
    if (a < 0).any() or (a > 1).any():
        raise ValueError("absorptions must lie in [0, 1]")
    rt = (1.0 - a) / 2.0
    return a, rt, rt.copy()


def polynomials_from_fit(parameterisation, absorptions, fit: InversionResult, degree: int = 3) -> StartingGuess:
    """A polynomial of ``degree`` in absorption through each parameter of a fit of the synthetic targets."""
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
    their closest reachable fit, as in any other inversion.  ``invert_kwargs``
    go to :func:`invert` (model, scattering, tol, ...).
    """
    p = get_parameterisation(parameterisation)
    a, r, t = starting_guess_targets(absorptions)
    fit = invert(r, t, p, start=start, **invert_kwargs)
    return polynomials_from_fit(p, a, fit, degree)
