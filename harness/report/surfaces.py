"""Figures of the parameter surfaces (:mod:`harness.fit.surfaces`): pyvista PNGs and an interactive HTML view.

* :func:`plot_surface` -- an off-screen pyvista PNG of one parameter surface
  with its fitted points, and a self-contained interactive HTML view
  (:func:`write_surface_html`);
* :func:`check_headless_rendering` -- whether VTK can render off screen here.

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
from pathlib import Path

import numpy as np

from harness.fit.surfaces import ParameterTable, SurfaceData, SurfaceFunction

__all__ = ["HEADLESS_PACKAGES", "check_headless_rendering", "plot_surface", "surface_grid", "write_surface_html"]

#: Debian packages VTK's off-screen EGL rendering needs.
HEADLESS_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri"

_PROBE = """
import os, sys
from harness.report.surfaces import _prepare_headless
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
