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
  surface functions, the table, and the table as a start;
* :func:`plot_surface` -- an off-screen pyvista PNG of one parameter surface
  with its fitted points, and a self-contained interactive HTML view.

Headless rendering: the VTK 9.x wheel from PyPI renders off screen through EGL
(Mesa's llvmpipe here) when there is no X display; :func:`plot_surface` selects
``vtkEGLRenderWindow`` in that case so VTK does not first try X.  pyvista's own
HTML export (``plotter.trame.export_html``) needs trame, a local trame server
and, in trame-vtklocal, a download: the HTML here is written by this module
instead (a canvas viewer, data embedded, no network).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator
from scipy.optimize import least_squares

from harness.model.hyperblend import Parameterisation, parameterisation as get_parameterisation
from harness.fit.inversion import (
    CONVERGED,
    CountingModel,
    ForwardModel,
    InversionResult,
    RenderedGrid,
    invert,
)

#: Functional form of each parameter's surface (HyperBlend 0.2; physical names by analogy).
SURFACE_FORMS = {"ad": "exp", "sd": "log", "ai": "power", "mf": "exp", "sigma_a": "exp", "sigma_s": "log", "g": "power"}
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
    rmse = float(np.sqrt(np.mean((_form(form, r, t, coefficients) - v) ** 2)))
    return SurfaceFunction(parameter, form, coefficients, rmse)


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
    predict_s: float  # producing the parameters (no render)
    total_s: float  # parameters and their rendered R, T
    evaluations: int
    forward_calls: int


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
                       table: ParameterTable, tol: float = 2.5e-4, **invert_kwargs) -> Comparison:
    """Score exact optimisation (grid start), surface functions, the table, and the table as a start."""
    p = get_parameterisation(parameterisation)
    r = np.asarray(r, dtype=float)
    t = np.asarray(t, dtype=float)
    scores, results = [], {}

    def score(method, x, rr, tt, predict_s, total_s, evaluations, calls):
        er, et = rr - r, tt - t
        e = np.maximum(np.abs(er), np.abs(et))
        scores.append(MethodScore(method, int(r.size), float(np.sqrt(np.mean(er**2))), float(np.sqrt(np.mean(et**2))),
                                  float(e.max()), float((e <= tol).mean()), predict_s, total_s, evaluations, calls))
        results[method] = (x, rr, tt)

    for method, start in (("optimisation (grid start)", grid), ("optimisation (table start)", table)):
        counting = CountingModel(model)
        t0 = time.perf_counter()
        fit = invert(r, t, p, model=counting, start=start, tol=tol, **invert_kwargs)
        elapsed = time.perf_counter() - t0
        score(method, fit.x, fit.reflectance, fit.transmittance, elapsed - counting.wall_s, elapsed,
              counting.evaluations, counting.calls)
    for method, predictor in (("surface functions", surfaces), ("lookup table", table)):
        counting = CountingModel(model)
        t0 = time.perf_counter()
        x = predictor(r, t)
        t1 = time.perf_counter()
        out = counting(p.to_leaf(x))
        t2 = time.perf_counter()
        score(method, x, np.asarray(out.reflectance), np.asarray(out.transmittance), t1 - t0, t2 - t0,
              counting.evaluations, counting.calls)
    return Comparison(tuple(scores), r, t, tol, results)


# --------------------------------------------------------------------------- figures


#: Debian packages VTK's off-screen EGL rendering needs.
HEADLESS_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri"

_PROBE = """
import os, sys
from harness.fit.surfaces import _prepare_headless
_prepare_headless()
import pyvista as pv
p = pv.Plotter(off_screen=True, window_size=[64, 48])
p.add_mesh(pv.Sphere())
img = p.screenshot(return_img=True)
print(type(p.ren_win).__name__, img.shape, int(img.std() > 1))
"""


def check_headless_rendering(timeout_s: float = 120.0) -> tuple[bool, str]:
    """Render a sphere off screen in a child process: (works, what it printed or why not).

    In a child so that a VTK without a usable OpenGL (it can abort the process)
    does not take the caller down.
    """
    import subprocess
    import sys

    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return False, f"off-screen VTK render did not finish in {timeout_s:g} s"
    lines = done.stdout.strip().splitlines()
    if done.returncode == 0 and lines and lines[-1].endswith(" 1"):
        return True, lines[-1]
    tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
    return False, (f"off-screen VTK render failed (exit {done.returncode}): {' | '.join(tail)}; "
                   f"on Debian install {HEADLESS_PACKAGES}")


def _prepare_headless() -> None:
    """Off-screen VTK without X: ask for the EGL render window (before VTK creates one)."""
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def surface_grid(data: SurfaceData, function: SurfaceFunction, table: ParameterTable | None = None,
                 resolution: tuple[int, int] = (60, 60)):
    """(R, T, Z) arrays of ``function`` over the data's (r, t) box; NaN outside the data's hull."""
    r = np.linspace(data.r.min(), data.r.max(), resolution[0])
    t = np.linspace(data.t.min(), data.t.max(), resolution[1])
    rr, tt = np.meshgrid(r, t, indexing="ij")
    z = function(rr, tt)
    table = table or ParameterTable.from_surface_data(data)
    outside = ~table.inside(rr.ravel(), tt.ravel()).reshape(rr.shape)
    return rr, tt, np.where(outside, np.nan, z)


def plot_surface(data: SurfaceData, function: SurfaceFunction, path, *, html_path=None,
                 window_size: tuple[int, int] = (1024, 768), title: str | None = None,
                 table: ParameterTable | None = None) -> dict:
    """Off-screen pyvista PNG of one parameter surface (fitted function) with its fitted points.

    Axes are drawn in the data's own ranges (each axis scaled to unit length for
    display).  Returns what was plotted: ``{"png", "html", "window_size",
    "points_range", "surface_range", "r_range", "t_range", "points"}``, the
    ranges read back from the pyvista meshes.
    """
    _prepare_headless()
    import pyvista as pv

    name = function.parameter
    values = data.value(name)
    rr, tt, zz = surface_grid(data, function, table)
    r_lo, r_hi = float(data.r.min()), float(data.r.max())
    t_lo, t_hi = float(data.t.min()), float(data.t.max())
    z_lo = float(min(values.min(), np.nanmin(zz)))
    z_hi = float(max(values.max(), np.nanmax(zz)))
    span = [max(r_hi - r_lo, 1e-12), max(t_hi - t_lo, 1e-12), max(z_hi - z_lo, 1e-12)]

    def unit(a, lo, s):
        return (np.asarray(a) - lo) / s

    surface = pv.StructuredGrid(unit(rr, r_lo, span[0]), unit(tt, t_lo, span[1]), unit(np.nan_to_num(zz, nan=z_lo), z_lo, span[2]))
    surface[name] = np.asarray(zz).ravel(order="F")
    surface = surface.extract_cells(np.flatnonzero(np.isfinite(_cell_values(zz))))
    points = pv.PolyData(np.column_stack([unit(data.r, r_lo, span[0]), unit(data.t, t_lo, span[1]),
                                          unit(values, z_lo, span[2])]))
    points[name] = values
    plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    plotter.set_background("white")
    plotter.add_mesh(surface, scalars=name, cmap="viridis", opacity=0.8, clim=(z_lo, z_hi),
                     scalar_bar_args={"title": f"{name} (surface)", "vertical": True, "color": "black",
                                      "position_x": 0.88, "position_y": 0.2, "height": 0.6})
    plotter.add_mesh(points, color="crimson", point_size=7, render_points_as_spheres=True, label="fitted points")
    plotter.show_grid(axes_ranges=[r_lo, r_hi, t_lo, t_hi, z_lo, z_hi], xtitle="R", ytitle="T", ztitle=name,
                      color="black", font_size=10, fmt="%.3g")
    plotter.add_text(title or function.formula, font_size=10, color="black", position="upper_left")
    plotter.camera_position = [(2.7, -1.6, 1.6), (0.5, 0.5, 0.42), (0, 0, 1)]
    image = plotter.screenshot(str(path), return_img=True)
    plotter.close()
    pts_z = points[name]
    info = {
        "png": str(path),
        "html": None,
        "window_size": tuple(int(v) for v in window_size),
        "image_shape": tuple(int(v) for v in image.shape),
        "points": int(points.n_points),
        "points_range": (float(np.min(pts_z)), float(np.max(pts_z))),
        "surface_range": (float(np.nanmin(surface[name])), float(np.nanmax(surface[name]))),
        "r_range": (r_lo + span[0] * points.bounds[0], r_lo + span[0] * points.bounds[1]),
        "t_range": (t_lo + span[1] * points.bounds[2], t_lo + span[1] * points.bounds[3]),
    }
    if html_path is not None:
        write_surface_html(html_path, data, function, rr, tt, zz)
        info["html"] = str(html_path)
    return info


def _cell_values(z: np.ndarray) -> np.ndarray:
    """Per cell of a structured grid of point values z (ni, nj): finite when all four corners are."""
    ok = np.isfinite(z)
    cells = ok[:-1, :-1] & ok[1:, :-1] & ok[:-1, 1:] & ok[1:, 1:]
    return np.where(cells.ravel(order="F"), 1.0, np.nan)


_HTML = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;margin:12px}} canvas{{border:1px solid #ccc;cursor:grab}}</style></head>
<body><h3>{title}</h3><p>{formula}. Drag to rotate, wheel to zoom. Surface: fitted function over the reachable
region; red: fitted points ({count}). Axes: R {r0:.4g}-{r1:.4g}, T {t0:.4g}-{t1:.4g}, {name} {z0:.4g}-{z1:.4g}.</p>
<canvas id="c" width="900" height="650"></canvas>
<script>
const D = {data};
const cv = document.getElementById('c'), g = cv.getContext('2d');
let az = -0.9, el = 0.5, zoom = 1.0, drag = null;
function proj(p) {{
  const x = p[0] - 0.5, y = p[1] - 0.5, z = p[2] - 0.5;
  const ca = Math.cos(az), sa = Math.sin(az), ce = Math.cos(el), se = Math.sin(el);
  const x1 = ca * x - sa * y, y1 = sa * x + ca * y;
  const y2 = ce * y1 - se * z, z2 = se * y1 + ce * z;
  const s = 420 * zoom;
  return [cv.width / 2 + s * x1, cv.height / 2 - s * z2, y2];
}}
function colour(v) {{
  const t = Math.max(0, Math.min(1, v)); const r = Math.round(68 + t * 185), gg = Math.round(1 + t * 230), b = Math.round(84 + t * (37 - 84) + (1 - t) * 60);
  return 'rgb(' + r + ',' + gg + ',' + b + ')';
}}
function draw() {{
  g.clearRect(0, 0, cv.width, cv.height);
  const quads = [];
  for (const q of D.quads) {{
    const ps = q.map(i => proj(D.vertices[i]));
    const depth = ps.reduce((a, p) => a + p[2], 0) / 4;
    const v = q.reduce((a, i) => a + D.vertices[i][2], 0) / 4;
    quads.push([depth, ps, v]);
  }}
  const pts = D.points.map(p => [proj(p)[2], proj(p)]);
  const items = quads.map(q => ['q', q[0], q]).concat(pts.map(p => ['p', p[0], p]));
  items.sort((a, b) => b[1] - a[1]);
  for (const it of items) {{
    if (it[0] === 'q') {{
      const ps = it[2][1]; g.beginPath(); g.moveTo(ps[0][0], ps[0][1]);
      for (let k = 1; k < 4; k++) g.lineTo(ps[k][0], ps[k][1]);
      g.closePath(); g.fillStyle = colour(it[2][2]); g.globalAlpha = 0.8; g.fill(); g.globalAlpha = 1;
    }} else {{
      const p = it[2][1]; g.beginPath(); g.arc(p[0], p[1], 3, 0, 2 * Math.PI); g.fillStyle = 'crimson'; g.fill();
    }}
  }}
  const axes = [[[0,0,0],[1,0,0],'R'],[[0,0,0],[0,1,0],'T'],[[0,0,0],[0,0,1],D.name]];
  g.strokeStyle = 'black'; g.fillStyle = 'black'; g.font = '14px sans-serif';
  for (const a of axes) {{
    const p0 = proj(a[0]), p1 = proj(a[1]);
    g.beginPath(); g.moveTo(p0[0], p0[1]); g.lineTo(p1[0], p1[1]); g.stroke(); g.fillText(a[2], p1[0] + 4, p1[1]);
  }}
}}
cv.onmousedown = e => {{ drag = [e.clientX, e.clientY]; }};
window.onmouseup = () => {{ drag = null; }};
window.onmousemove = e => {{ if (!drag) return; az += (e.clientX - drag[0]) * 0.01; el += (e.clientY - drag[1]) * 0.01;
  el = Math.max(-1.5, Math.min(1.5, el)); drag = [e.clientX, e.clientY]; draw(); }};
cv.onwheel = e => {{ e.preventDefault(); zoom *= e.deltaY < 0 ? 1.1 : 1 / 1.1; draw(); }};
draw();
</script></body></html>
"""


def write_surface_html(path, data: SurfaceData, function: SurfaceFunction, rr, tt, zz) -> None:
    """A self-contained interactive HTML view (canvas, no external scripts) of one surface and its points."""
    name = function.parameter
    values = data.value(name)
    r0, r1, t0, t1 = float(rr.min()), float(rr.max()), float(tt.min()), float(tt.max())
    z0 = float(min(values.min(), np.nanmin(zz)))
    z1 = float(max(values.max(), np.nanmax(zz)))
    s = [max(r1 - r0, 1e-12), max(t1 - t0, 1e-12), max(z1 - z0, 1e-12)]
    ni, nj = rr.shape
    vertices = [[(rr[i, j] - r0) / s[0], (tt[i, j] - t0) / s[1], (zz[i, j] - z0) / s[2] if np.isfinite(zz[i, j]) else None]
                for i in range(ni) for j in range(nj)]
    quads = [[i * nj + j, (i + 1) * nj + j, (i + 1) * nj + j + 1, i * nj + j + 1]
             for i in range(ni - 1) for j in range(nj - 1)
             if all(vertices[k][2] is not None for k in (i * nj + j, (i + 1) * nj + j, (i + 1) * nj + j + 1, i * nj + j + 1))]
    points = [[(a - r0) / s[0], (b - t0) / s[1], (c - z0) / s[2]] for a, b, c in zip(data.r, data.t, values)]
    payload = {"name": name, "vertices": [[round(v, 5) if v is not None else 0.0 for v in p] for p in vertices],
               "quads": quads, "points": [[round(v, 5) for v in p] for p in points]}
    Path(path).write_text(_HTML.format(title=f"{name} over (R, T)", formula=function.formula, count=len(points),
                                       r0=r0, r1=r1, t0=t0, t1=t1, z0=z0, z1=z1, name=name,
                                       data=json.dumps(payload, separators=(",", ":"))))
