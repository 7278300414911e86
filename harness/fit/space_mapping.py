"""Output space mapping: the per-wavelength inversion run on a cheap surrogate, corrected by the real model.

POV-Ray's single scattering and its closed form
(:func:`harness.fit.inversion.closed_form_model`) are the same physics up to
the media's sampling error: within 3e-5 in R and 1.2e-4 in T at the fitted
points of an ANGERS leaf (an03r0001, 2,051 wavelengths).  So the batched
Levenberg-Marquardt of :func:`harness.fit.inversion.invert` can search on the
surrogate s, with no render, and the renderer m only corrects it, one
evaluation per target and call:

    x_0     = argmin |s(x) - y|^2 + prior
    d_k     = m(x_k) - s(x_k)                           (one call of m)
    x_{k+1} = argmin |s(x) + d_k - y|^2 + prior,  started at x_k

The prior's centre u_prior stays the original start through every correction,
so that every correction solves the same regularised problem as the direct fit.  A
fixed point x* has m(x*) = s(x*) + d_k and, inside the bounds,
J_s(x*)^T (m(x*) - y) + w^2 (u* - u_prior) = 0, the direct fit's condition with
J_s for J_m.  For a target within reach that is m(x*) = y, the direct fit's
answer; out of reach the two differ by (J_m - J_s)^T (m - y), the slope of the
defect times the residual.  Every value reported is the model's own, and a
correction that moves a target's model values farther from it, in (R, T)
distance, is undone.  The surrogate fits converge to tol / 10, so that a
correction is not cut short by the surrogate fit's own stopping.

Statuses, judged on the model's values: ``converged`` (max(|dR|, |dT|) <= tol),
``stationary`` (a correction gained less (R, T) distance than the direct fit's
``patience`` rule asks over its batches,
:func:`~harness.fit.inversion.negligible_gain`, or lost), and
``max-iterations`` (``corrections`` ran out).

References
----------
J. W. Bandler, Q. S. Cheng, S. A. Dakroury, A. S. Mohamed, M. H. Bakr,
K. Madsen, J. Sondergaard (2004), "Space mapping: the state of the art",
IEEE Trans. Microwave Theory Tech. 52(1), 337-361 (output space mapping).
K. Bohmer, P. Hemker, H. J. Stetter (1984), "The defect correction approach",
Computing Suppl. 5, 1-32.
"""

from __future__ import annotations

import time

import numpy as np

from harness.fit.inversion import (
    CONVERGED,
    MAX_ITERATIONS,
    RUNNING,
    STATIONARY,
    CountingModel,
    ForwardModel,
    InversionResult,
    RenderedGrid,
    check_targets,
    invert,
    negligible_gain,
    result_over_targets,
    starting_points,
    within_tolerance,
)
from harness.model.hyperblend import Parameterisation, parameterisation as get_parameterisation
from harness.progress import NO_PROGRESS, Progress

__all__ = ["feasible_targets", "mapped_inversion"]


def feasible_targets(targets: np.ndarray) -> np.ndarray:
    """Targets (R, T) moved into R, T >= 0 and R + T <= 1.

    A corrected target y - d may fall just outside what any leaf can have when
    the true target sits on the edge; the surrogate's fit needs a valid one.

    Parameters
    ----------
    targets : array_like, shape (W, 2)
        R and T factors (unitless).

    Returns
    -------
    ndarray, shape (W, 2)
        R and T clipped at 0; a pair summing above 1 scaled down onto R + T = 1.
    """
    out = np.clip(np.asarray(targets, dtype=float), 0.0, None)
    total = out.sum(axis=1, keepdims=True)
    return np.where(total > 1.0, out / np.where(total > 0, total, 1.0), out)


def mapped_inversion(
    reflectance,
    transmittance,
    parameterisation: Parameterisation | str,
    *,
    model: ForwardModel,
    surrogate: ForwardModel,
    start=None,
    prior=None,
    corrections: int = 5,
    tol: float = 2.5e-4,
    ftol: float = 1e-3,
    progress: Progress = NO_PROGRESS,
    **lm_options,
) -> InversionResult:
    """Fit W targets on ``surrogate`` and correct the fit by ``model`` (output space mapping).

    :func:`harness.fit.inversion.invert` with ``surrogate=`` calls this; use that.

    Parameters
    ----------
    reflectance, transmittance : array_like, shape (W,)
        Target R and T factors (dimensionless), as for :func:`~harness.fit.inversion.invert`.
    parameterisation : {"hyperblend", "physical"} or Parameterisation
        The coordinates x that are fitted (:mod:`harness.model.hyperblend`).
    model : callable
        The model whose values are reported (POV-Ray renders): ``model(LeafParams)``.
    surrogate : callable
        A cheap model of the same physics that the optimiser runs on.
    start : optional
        Starting points as for ``invert``; default a :class:`~harness.fit.inversion.RenderedGrid`
        evaluated on the surrogate.
    prior : optional
        Centre of the prior term (default the starting points), kept through every correction.
    corrections : int
        Largest number of corrections after the first model call (>= 0).
    tol : float
        Convergence on the model's values: max(|dR|, |dT|) <= tol (unitless).
    ftol : float
        Relative part of the stationary gain (module docstring), and the surrogate fits' ``ftol``.
    progress : Progress
        Counts the targets that finish.
    **lm_options
        ``invert``'s optimiser options for the surrogate fits (max_iterations, jacobian, ...).

    Returns
    -------
    InversionResult
        R and T are the model's; ``iterations`` and ``evaluations`` count model
        evaluations per target (one per call), ``surrogate_evaluations`` the
        surrogate's in all.
    """
    if corrections < 0:
        raise ValueError(f"corrections must be >= 0, got {corrections}")
    p = get_parameterisation(parameterisation)
    r_all, t_all, valid = check_targets(reflectance, transmittance)
    started = time.perf_counter()
    counting = CountingModel(model)
    cheap = CountingModel(surrogate)
    if start is None and valid.any():
        start = RenderedGrid.build(p, model=cheap)
    x0_all = starting_points(start, p, r_all, t_all, valid)
    prior_all = x0_all if prior is None else starting_points(prior, p, r_all, t_all, valid, "prior")
    idx = np.flatnonzero(valid)
    y = np.column_stack([r_all[idx], t_all[idx]])
    centre = prior_all[idx]
    options = dict(lm_options, tol=tol / 10, ftol=ftol, model=cheap)

    def surrogate_fit(targets, at, rows):
        """The surrogate's optimum for ``targets`` from ``at``, and its R, T there."""
        fit = invert(targets[:, 0], targets[:, 1], p, start=at, prior=centre[rows], **options)
        return fit.x, np.column_stack([fit.reflectance, fit.transmittance])

    W = idx.size
    status = np.full(W, RUNNING, dtype=object)
    batches = np.zeros(W, int)
    history: list[dict] = []
    x, f = np.empty((0, p.size)), np.empty((0, 2))
    progress.start(W, f"fit {W} targets")
    try:
        if W:
            x, s_x = surrogate_fit(y, x0_all[idx], np.arange(W))
            f = _timed(counting, p, x, history)
            batches += 1
        finished = 0
        for k in range(corrections + 1):
            status[(status == RUNNING) & within_tolerance(f, y, tol)] = CONVERGED
            run = np.flatnonzero(status == RUNNING)
            if k == corrections:
                status[run] = MAX_ITERATIONS
            progress.advance(int((status != RUNNING).sum()) - finished)
            finished = int((status != RUNNING).sum())
            if finished == W:
                break
            trial, s_trial = surrogate_fit(feasible_targets(y[run] - (f[run] - s_x[run])), x[run], run)
            f_trial = _timed(counting, p, trial, history)
            batches[run] += 1
            d_old = np.hypot(*(f[run] - y[run]).T)
            d_new = np.hypot(*(f_trial - y[run]).T)
            better = d_new < d_old
            keep = run[better]
            x[keep], s_x[keep], f[keep] = trial[better], s_trial[better], f_trial[better]
            stalled = negligible_gain(d_old, np.minimum(d_old, d_new), tol, ftol)
            status[run[stalled & ~within_tolerance(f[run], y[run], tol)]] = STATIONARY
    finally:
        progress.close()
    return result_over_targets(p, valid, x0_all, x, f, r_all, t_all, status, batches, batches, counting,
                               time.perf_counter() - started, history, surrogate_evaluations=cheap.evaluations)


def _timed(model: CountingModel, p: Parameterisation, x: np.ndarray, history: list) -> np.ndarray:
    """(K, 2) R and T of ``model`` at the K points x, with one history row."""
    begin = time.perf_counter()
    out = model(p.to_leaf(x))
    values = np.column_stack([np.asarray(out.reflectance, float), np.asarray(out.transmittance, float)])
    history.append({"active": int(x.shape[0]), "evaluations": int(x.shape[0]), "wall_s": time.perf_counter() - begin})
    return values
