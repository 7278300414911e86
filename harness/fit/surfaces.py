"""Parameter surfaces over (R, T): fitted points, HyperBlend 0.2's surface functions, a lookup table.

HyperBlend 0.2 replaces the per-wavelength optimisation by functions of the
target: it fits evenly spaced (r, t) pairs over the region the model can reach,
then fits one surface per parameter::

    ad = a e^(b r) + c e^(d t)      sd = a ln(b r) + c ln(d t)
    ai = a r^b + c t^d              mf = a e^(b r) + c e^(d t)

This module does the same for a forward model of this harness:

* :func:`lattice_targets` -- evenly spaced (r, t) pairs with r + t <= 1, kept
  where a :class:`harness.fit.inversion.RenderedGrid` says the model comes near;
* :func:`fit_surface_data` -- their fits (one batched inversion); the converged
  ones are the surface data;
* :func:`fit_surface_functions` -- the four functional forms (``sigma_a`` like
  ``ad``, ``sigma_s`` like ``sd``, ``g`` like ``ai`` for the physical
  parameterisation).  ``a ln(b r) + c ln(d t)`` is ``A + a ln r + c ln t`` with
  A = a ln b + c ln d: b and d are not separately identifiable, so it is fitted
  linearly and reported with b = d;
* :class:`ParameterTable` -- an interpolating lookup table (linear on the
  Delaunay triangulation of the data, nearest point outside it), usable as the
  optimiser's start (``invert(..., start=table)``);
* :func:`compare_inversions` -- accuracy and speed of exact optimisation,
  surface functions, the table, the table as a start, and the inverse table of
  exact nodes (:class:`harness.fit.inverse_table.InverseTable`).

The figures of the surfaces are drawn by :mod:`harness.report.surfaces`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from scipy.optimize import least_squares

from harness.tools import rmse
from harness.model.hyperblend import Parameterisation, parameterisation as get_parameterisation
from harness.fit.inversion import (
    CONVERGED,
    CountingModel,
    ForwardModel,
    InversionResult,
    RenderedGrid,
    invert,
)

__all__ = ["PREDICTION_REPEATS", "SURFACE_FORMS", "Comparison", "MethodScore", "ParameterTable", "SurfaceData", "SurfaceFunction",
           "SurfaceModel", "compare_inversions", "fit_surface_data", "fit_surface_function", "fit_surface_functions",
           "held_out_targets", "lattice_targets", "surface_data_from_fit"]

#: Functional form of each parameter's surface (HyperBlend 0.2; physical names by analogy).
SURFACE_FORMS = {"ad": "exp", "sd": "log", "ai": "power", "mf": "exp", "sigma_a": "exp", "sigma_s": "log", "g": "power"}
#: Predictions of a fast method timed per comparison (their median is its time: one batch takes microseconds).
PREDICTION_REPEATS = 9
#: Smallest r, t put into ln and powers.
TINY = 1e-6


# --------------------------------------------------------------------------- data


def lattice_targets(grid: RenderedGrid | None = None, r_step: float = 0.005, t_step: float = 0.02,
                    r_max: float | None = None, t_max: float = 1.0, reach: float | None = None):
    """Evenly spaced (r, t) with r, t > 0 and r + t <= 1, kept near what ``grid`` rendered.

    A lattice point is kept when a grid leaf lies within ``reach`` (default
    1.5 lattice steps in each of r, t, scaled) of it; ``r_max`` defaults to the
    grid's largest R.
    """
    if grid is not None and r_max is None:
        r_max = float(np.nanmax(grid.reflectance))
    r_max = 1.0 if r_max is None else r_max
    r = np.arange(r_step, r_max + 1e-12, r_step)
    t = np.arange(t_step, t_max + 1e-12, t_step)
    rr, tt = (a.reshape(-1) for a in np.meshgrid(r, t, indexing="ij"))
    keep = rr + tt <= 1.0
    rr, tt = rr[keep], tt[keep]
    if grid is not None:
        reach = 1.5 if reach is None else reach
        d = np.hypot((rr[:, None] - grid.reflectance) / r_step, (tt[:, None] - grid.transmittance) / t_step)
        near = d.min(axis=1) <= reach
        rr, tt = rr[near], tt[near]
    return rr, tt


@dataclass(frozen=True, eq=False)
class SurfaceData:
    """Fitted lattice points: the data of the parameter surfaces."""

    parameterisation: Parameterisation
    r: np.ndarray  # (K,) target r of the converged fits
    t: np.ndarray  # (K,)
    x: np.ndarray  # (K, n) fitted parameters
    fit: InversionResult  # the whole lattice, converged or not
    wall_s: float = 0.0

    @property
    def names(self) -> tuple[str, ...]:
        return self.parameterisation.names

    def value(self, name: str) -> np.ndarray:
        return self.x[:, self.names.index(name)]


def surface_data_from_fit(parameterisation, fit: InversionResult, wall_s: float = 0.0) -> SurfaceData:
    """The converged problems of a lattice fit."""
    p = get_parameterisation(parameterisation)
    ok = fit.status == CONVERGED
    return SurfaceData(p, fit.target_reflectance[ok], fit.target_transmittance[ok], fit.x[ok], fit, wall_s)


def fit_surface_data(parameterisation, *, model: ForwardModel, grid: RenderedGrid | None = None, start=None,
                     r_step: float = 0.005, t_step: float = 0.02, **invert_kwargs) -> SurfaceData:
    """Fit the lattice (one batched inversion); keep the converged points.

    ``start`` defaults to ``grid``.  Started from the smooth starting-guess
    polynomials instead (:class:`harness.fit.inversion.StartingGuess`, as
    HyperBlend does), the fits stay on one branch of the degenerate solution
    set and the surfaces are smoother (closed-form test: table T RMSE 0.033
    against 0.054 from the grid start), at the price of the few lattice
    points the polynomial start does not bring home.
    """
    p = get_parameterisation(parameterisation)
    grid = grid if grid is not None else RenderedGrid.build(p, model=model)
    r, t = lattice_targets(grid, r_step, t_step)
    t0 = time.perf_counter()
    fit = invert(r, t, p, model=model, start=grid if start is None else start, **invert_kwargs)
    return surface_data_from_fit(p, fit, time.perf_counter() - t0)


# --------------------------------------------------------------------------- surface functions


def _form(name: str, r, t, c):
    r = np.maximum(np.asarray(r, dtype=float), TINY)
    t = np.maximum(np.asarray(t, dtype=float), TINY)
    a, b, cc, d = c
    if name == "exp":
        return a * np.exp(b * r) + cc * np.exp(d * t)
    if name == "log":
        return a * np.log(b * r) + cc * np.log(d * t)
    if name == "power":
        return a * r**b + cc * t**d
    raise ValueError(f"unknown surface form {name!r}")


@dataclass(frozen=True)
class SurfaceFunction:
    """One parameter as a function of (r, t): ``form`` with coefficients (a, b, c, d)."""

    parameter: str
    form: str  # "exp", "log", "power"
    coefficients: tuple[float, float, float, float]
    rmse: float  # on the data it was fitted to

    def __call__(self, r, t) -> np.ndarray:
        return _form(self.form, r, t, self.coefficients)

    @property
    def formula(self) -> str:
        a, b, c, d = self.coefficients
        text = {"exp": "{a:.4g} e^({b:.4g} r) + {c:.4g} e^({d:.4g} t)",
                "log": "{a:.4g} ln({b:.4g} r) + {c:.4g} ln({d:.4g} t)",
                "power": "{a:.4g} r^{b:.4g} + {c:.4g} t^{d:.4g}"}[self.form]
        return f"{self.parameter} = " + text.format(a=a, b=b, c=c, d=d)


def fit_surface_function(parameter: str, r, t, values, form: str | None = None) -> SurfaceFunction:
    """Least-squares fit of one functional form to (r, t) -> values."""
    form = form or SURFACE_FORMS.get(parameter, "exp")
    r, t, v = (np.asarray(a, dtype=float) for a in (r, t, values))
    scale = max(float(np.ptp(v)), 1e-12)
    if form == "log":
        # A + a ln r + c ln t is linear; report b = d = exp(A / (a + c))
        design = np.column_stack([np.ones_like(r), np.log(np.maximum(r, TINY)), np.log(np.maximum(t, TINY))])
        (big_a, a, c), *_ = np.linalg.lstsq(design, v, rcond=None)
        b = float(np.exp(np.clip(big_a / (a + c), -700, 700))) if abs(a + c) > 1e-12 else 1.0
        if abs(a + c) <= 1e-12 or not np.isfinite(b):
            b, c_d = 1.0, float(np.exp(np.clip(big_a / c, -700, 700))) if abs(c) > 1e-12 else 1.0
            coefficients = (float(a), b, float(c), c_d)
        else:
            coefficients = (float(a), b, float(c), b)
    else:
        if form == "exp":
            starts = [(np.mean(v) / 2, 0.0, np.mean(v) / 2, 0.0), (np.mean(v), -5.0, 0.1, -5.0), (0.1, 5.0, np.mean(v), -2.0)]
            bounds = ([-np.inf, -100, -np.inf, -100], [np.inf, 100, np.inf, 100])
        else:
            starts = [(np.mean(v), 0.5, np.mean(v), 0.5), (np.mean(v), 1.0, 0.1, 2.0), (0.1, 0.2, np.mean(v), 0.2)]
            bounds = ([-np.inf, 1e-3, -np.inf, 1e-3], [np.inf, 10, np.inf, 10])
        best = None
        for x0 in starts:
            res = least_squares(lambda c: (_form(form, r, t, c) - v) / scale, x0, bounds=bounds, max_nfev=2000)
            if best is None or res.cost < best.cost:
                best = res
        coefficients = tuple(float(c) for c in best.x)
    rmse_value = rmse(_form(form, r, t, coefficients) - v)
    return SurfaceFunction(parameter, form, coefficients, rmse_value)


@dataclass(frozen=True, eq=False)
class SurfaceModel:
    """All parameters' surface functions: ``model(r, t) -> (W, n)`` clipped into the search box."""

    parameterisation: Parameterisation
    functions: tuple[SurfaceFunction, ...]

    def __call__(self, reflectance, transmittance) -> np.ndarray:
        r = np.asarray(reflectance, dtype=float).reshape(-1)
        t = np.asarray(transmittance, dtype=float).reshape(-1)
        return self.parameterisation.clip(np.column_stack([f(r, t) for f in self.functions]))


def fit_surface_functions(data: SurfaceData) -> SurfaceModel:
    """HyperBlend 0.2's surface function for every parameter of ``data``."""
    return SurfaceModel(data.parameterisation,
                        tuple(fit_surface_function(n, data.r, data.t, data.value(n)) for n in data.names))


# --------------------------------------------------------------------------- lookup table


class ParameterTable:
    """Interpolating lookup table (r, t) -> parameters, built from fitted points.

    Linear interpolation on the Delaunay triangulation of the points (r and t
    rescaled to unit range first); outside their convex hull, the nearest
    point.  ``table(R, T)`` is (W, n), inside the search box: it can be handed
    to :func:`harness.fit.inversion.invert` as ``start``.
    """

    def __init__(self, parameterisation, r, t, x):
        self.parameterisation = get_parameterisation(parameterisation)
        self.r = np.asarray(r, dtype=float).reshape(-1)
        self.t = np.asarray(t, dtype=float).reshape(-1)
        self.x = np.asarray(x, dtype=float).reshape(self.r.size, -1)
        if self.r.size < 3:
            raise ValueError(f"a lookup table needs at least 3 points, got {self.r.size}")
        points = np.column_stack([self.r, self.t])
        self._linear = LinearNDInterpolator(points, self.x, rescale=True)
        self._nearest = NearestNDInterpolator(points, self.x, rescale=True)

    @classmethod
    def from_surface_data(cls, data: SurfaceData) -> "ParameterTable":
        return cls(data.parameterisation, data.r, data.t, data.x)

    def inside(self, reflectance, transmittance) -> np.ndarray:
        """Whether each (R, T) lies inside the table's convex hull."""
        q = np.column_stack([np.ravel(reflectance), np.ravel(transmittance)])
        return np.isfinite(self._linear(q)).all(axis=1)

    def __call__(self, reflectance, transmittance) -> np.ndarray:
        q = np.column_stack([np.ravel(reflectance), np.ravel(transmittance)]).astype(float)
        out = self._linear(q)
        bad = ~np.isfinite(out).all(axis=1)
        if bad.any():
            out[bad] = self._nearest(q[bad])
        return self.parameterisation.clip(out)

    def save(self, path) -> None:
        np.savez(path, parameterisation=self.parameterisation.name, r=self.r, t=self.t, x=self.x)

    @classmethod
    def load(cls, path) -> "ParameterTable":
        with np.load(path) as data:
            return cls(str(data["parameterisation"]), data["r"], data["t"], data["x"])


# --------------------------------------------------------------------------- comparison


@dataclass(frozen=True)
class MethodScore:
    """Accuracy and cost of one inversion method on the test targets."""

    method: str
    targets: int
    rmse_r: float
    rmse_t: float
    max_error: float
    within_tol: float  # fraction with max(|dR|, |dT|) <= tol
    predict_s: float  # producing the parameters outside the model (median of repeats for the fast methods)
    total_s: float  # parameters and their rendered R, T
    evaluations: int
    forward_calls: int
    parameters_s: float  # wall time to the parameters: an optimisation's model calls included, no render after

    def speedup(self, other: "MethodScore") -> float:
        """How many times faster than ``other`` this method gets its parameters."""
        return other.parameters_s / max(self.parameters_s, 1e-12)

    def total_speedup(self, other: "MethodScore") -> float:
        """How many times faster than ``other`` this method gets its parameters and their rendered R, T."""
        return other.total_s / max(self.total_s, 1e-12)


@dataclass(frozen=True, eq=False)
class Comparison:
    scores: tuple[MethodScore, ...]
    r: np.ndarray
    t: np.ndarray
    tol: float
    results: dict = field(default_factory=dict)  # method -> (x, R, T)

    def score(self, method: str) -> MethodScore:
        return next(s for s in self.scores if s.method == method)


def held_out_targets(grid: RenderedGrid, table: ParameterTable, count: int = 200, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """(r, t) of ``count`` random reachable targets inside the table's hull: rendered leaves near the grid's leaves.

    Each is a grid leaf's (R, T) moved by a random fraction towards another's,
    then kept if inside the table's hull; exact reachability is left to the
    optimiser's verdict (the comparison reports each method's misses).
    """
    rng = np.random.default_rng(seed)
    ok = np.isfinite(grid.reflectance) & (grid.reflectance + grid.transmittance <= 1)
    r0, t0 = grid.reflectance[ok], grid.transmittance[ok]
    out_r, out_t = [], []
    for _ in range(50):
        i, j = rng.integers(0, r0.size, (2, 4 * count))
        w = rng.uniform(0, 0.3, 4 * count)
        r = (1 - w) * r0[i] + w * r0[j]
        t = (1 - w) * t0[i] + w * t0[j]
        keep = table.inside(r, t) & (r + t <= 1) & (r > 0) & (t > 0)
        out_r.append(r[keep])
        out_t.append(t[keep])
        if sum(a.size for a in out_r) >= count:
            break
    return np.concatenate(out_r)[:count], np.concatenate(out_t)[:count]


def compare_inversions(r, t, parameterisation, *, model: ForwardModel, grid: RenderedGrid, surfaces: SurfaceModel,
                       table: ParameterTable, inverse_table=None, tol: float = 2.5e-4,
                       repeats: int = PREDICTION_REPEATS, **invert_kwargs) -> Comparison:
    """Score exact optimisation (grid start), surface functions, the table, the table as a start, and
    ``inverse_table`` (a :class:`harness.fit.inverse_table.InverseTable`) if given.

    Each fast method's parameters are rendered once by ``model``; their time is the median
    of ``repeats`` predictions (a batch takes microseconds, below the clock's noise for one).
    """
    p = get_parameterisation(parameterisation)
    r = np.asarray(r, dtype=float)
    t = np.asarray(t, dtype=float)
    scores, results = [], {}

    def score(method, x, rr, tt, predict_s, total_s, evaluations, calls, parameters_s):
        er, et = rr - r, tt - t
        e = np.maximum(np.abs(er), np.abs(et))
        scores.append(MethodScore(method, int(r.size), rmse(er), rmse(et), float(e.max()), float((e <= tol).mean()),
                                  predict_s, total_s, evaluations, calls, parameters_s))
        results[method] = (x, rr, tt)

    for method, start in (("optimisation (grid start)", grid), ("optimisation (table start)", table)):
        counting = CountingModel(model)
        t0 = time.perf_counter()
        fit = invert(r, t, p, model=counting, start=start, tol=tol, **invert_kwargs)
        elapsed = time.perf_counter() - t0
        score(method, fit.x, fit.reflectance, fit.transmittance, elapsed - counting.wall_s, elapsed,
              counting.evaluations, counting.calls, elapsed)
    fast = [("surface functions", surfaces), ("lookup table", table)]
    if inverse_table is not None:
        fast.append(("inverse table", inverse_table))
    for method, predictor in fast:
        timings = []
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            x = predictor(r, t)
            timings.append(time.perf_counter() - t0)
        predict_s = float(np.median(timings))
        counting = CountingModel(model)
        out = counting(p.to_leaf(x))
        score(method, x, np.asarray(out.reflectance), np.asarray(out.transmittance), predict_s,
              predict_s + counting.wall_s, counting.evaluations, counting.calls, predict_s)
    return Comparison(tuple(scores), r, t, tol, results)
