"""Figures of the parameter surfaces (:mod:`harness.fit.surfaces`): pyvista PNGs and interactive HTML views.

* :func:`plot_surface` -- an off-screen pyvista PNG of one parameter surface
  with its fitted points and, optionally, the same scene as an interactive
  HTML view (:func:`export_scene_html`);
* :func:`export_scene_html` -- pyvista's own vtk.js export of a plotter
  (``plotter.trame.export_html`` of trame-pyvista: one self-contained HTML file,
  the scene embedded), made reproducible;
* :func:`check_headless_rendering` -- whether VTK can render off screen here.

Headless rendering: the VTK 9.x wheel from PyPI renders off screen through EGL
(Mesa's llvmpipe here) when there is no X display; :func:`plot_surface` selects
``vtkEGLRenderWindow`` in that case so VTK does not first try X.

The HTML export starts trame's server in this process (local, no port is
opened to the outside) to serialise the scene.  Three things are done to
pyvista's output so that a rerun writes the same bytes and the page needs no
network: the scene's object ids (memory addresses) are renumbered in order,
its zip archive is written with a fixed date, and the viewer's favicon links
(to the vtk.js web site) are made empty data URLs.  trame-vtklocal, which
trame-pyvista loads, downloads VTK's WebAssembly build when its server starts;
the vtk.js export does not use it, so an empty folder is named instead
(``VTK_WASM_DIR_OVERRIDE``) and nothing is downloaded.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import os
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from harness.fit.surfaces import ParameterTable, SurfaceData, SurfaceFunction

__all__ = ["AXIS_FONT_SIZE", "HEADLESS_PACKAGES", "TITLE_FONT_SIZE", "check_headless_rendering", "export_scene_html",
           "plot_surface", "reproducible_scene", "surface_grid", "surface_plotter"]

#: Debian packages VTK's off-screen EGL rendering needs.
HEADLESS_PACKAGES = "libegl1 libegl-mesa0 libgl1-mesa-dri"
#: pyvista font size of the axis titles and labels and the colour bar's text.  VTK scales the cube
#: axes' text with the window: at the default 1024 x 768 the labels' digits come out 17-19 px tall
#: across the line of text (measured in tests/test_surfaces.py), 16 px text's digits are 12 px; the
#: old size 10 gave 8-11 px.
AXIS_FONT_SIZE = 18
#: pyvista font size of the title line (a corner annotation, which VTK scales up too: about 19 px digits).
TITLE_FONT_SIZE = 10
#: What the exported viewer would fetch from the vtk.js web site (favicons), and what replaces it.
_OFFLINE = {"https://kitware.github.io/vtk-js/icon/favicon-": "data:,favicon-"}
#: The caption over an exported view, in the top left corner above vtk.js's canvas; the viewer empties
#: the element it draws in (``.content``, else ``<body>``), so it is given a ``.content`` of its own.
_CAPTION = ('<div style="position:fixed;top:4px;left:8px;right:8px;z-index:10;font:14px sans-serif;color:#000;'
            'background:rgba(255,255,255,0.8);padding:2px 4px">{}</div>'
            '<div class="content" style="position:absolute;top:0;left:0;width:100vw;height:100vh"></div>')
#: A VTK object id in the exported scene: a 16-hex-digit address, quoted, in ``${...}`` or before ``-dataset``.
_SCENE_ID = re.compile(r'(?<=["{])([0-9a-f]{16})(?=["}-])')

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


def surface_plotter(data: SurfaceData, function: SurfaceFunction, *, window_size: tuple[int, int] = (1024, 768),
                    title: str | None = None, table: ParameterTable | None = None):
    """The off-screen pyvista scene of one parameter surface and its fitted points, not yet rendered.

    Axes are drawn in the data's own ranges (each axis scaled to unit length for
    display), their text at :data:`AXIS_FONT_SIZE`, the title at
    :data:`TITLE_FONT_SIZE`.

    Returns
    -------
    (pyvista.Plotter, dict)
        The plotter (the caller closes it) and what it shows: ``{"window_size", "points",
        "points_range", "surface_range", "r_range", "t_range"}``, read back from the meshes, and
        ``"z_range"``, the parameter's axis.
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
                                      "position_x": 0.86, "position_y": 0.2, "height": 0.6, "width": 0.1,
                                      "title_font_size": AXIS_FONT_SIZE, "label_font_size": AXIS_FONT_SIZE,
                                      "fmt": "%.3g"})
    plotter.add_mesh(points, color="crimson", point_size=7, render_points_as_spheres=True, label="fitted points")
    plotter.show_grid(axes_ranges=[r_lo, r_hi, t_lo, t_hi, z_lo, z_hi], xtitle="R", ytitle="T", ztitle=name,
                      color="black", font_size=AXIS_FONT_SIZE, fmt="%.3g", n_xlabels=4, n_ylabels=4, n_zlabels=4)
    plotter.add_text(title or function.formula, font_size=TITLE_FONT_SIZE, color="black", position="upper_left")
    plotter.camera_position = [(2.7, -1.6, 1.6), (0.5, 0.5, 0.42), (0, 0, 1)]
    pts_z = points[name]
    shown = {
        "window_size": tuple(int(v) for v in window_size),
        "points": int(points.n_points),
        "points_range": (float(np.min(pts_z)), float(np.max(pts_z))),
        "surface_range": (float(np.nanmin(surface[name])), float(np.nanmax(surface[name]))),
        "r_range": (r_lo + span[0] * points.bounds[0], r_lo + span[0] * points.bounds[1]),
        "t_range": (t_lo + span[1] * points.bounds[2], t_lo + span[1] * points.bounds[3]),
        "z_range": (z_lo, z_hi),
    }
    return plotter, shown


def plot_surface(data: SurfaceData, function: SurfaceFunction, path, *, html_path=None,
                 window_size: tuple[int, int] = (1024, 768), title: str | None = None,
                 table: ParameterTable | None = None) -> dict:
    """Off-screen pyvista PNG of one parameter surface (fitted function) with its fitted points.

    The scene is :func:`surface_plotter`'s.  With ``html_path``, the same scene is
    written there as pyvista's interactive vtk.js view (:func:`export_scene_html`).
    Returns what was plotted: ``{"png", "html", "window_size", "image_shape",
    "points_range", "surface_range", "r_range", "t_range", "points"}``, the ranges
    read back from the pyvista meshes.
    """
    plotter, shown = surface_plotter(data, function, window_size=window_size, title=title, table=table)
    try:
        image = plotter.screenshot(str(path), return_img=True)
        if html_path is not None:
            export_scene_html(plotter, html_path, title=f"{function.parameter} over (R, T): {function.formula}",
                              caption=_axes_caption(function, shown))
    finally:
        plotter.close()
    return {"png": str(path), "html": None if html_path is None else str(html_path),
            "image_shape": tuple(int(v) for v in image.shape), **shown}


def _axes_caption(function: SurfaceFunction, shown: dict) -> str:
    """What the HTML view's axes (0-1 each: vtk.js labels the display box, not the data) stand for."""
    (r0, r1), (t0, t1) = shown["r_range"], shown["t_range"]
    z0, z1 = shown["z_range"]
    return (f"{function.formula}. Surface: the fitted function; points: the fitted values. Axes scaled to 0-1: "
            f"R {r0:.3g}-{r1:.3g}, T {t0:.3g}-{t1:.3g}, {function.parameter} {z0:.3g}-{z1:.3g}. "
            "Drag to rotate, wheel to zoom.")


def _cell_values(z: np.ndarray) -> np.ndarray:
    """Per cell of a structured grid of point values z (ni, nj): finite when all four corners are."""
    ok = np.isfinite(z)
    cells = ok[:-1, :-1] & ok[1:, :-1] & ok[:-1, 1:] & ok[1:, 1:]
    return np.where(cells.ravel(order="F"), 1.0, np.nan)


def reproducible_scene(scene_json: bytes) -> bytes:
    """The vtksz archive (a zip of ``index.json``) of an exported scene, the same bytes for the same scene.

    ``scene_json`` is what ``plotter.trame.export_vtksz(format="json")`` returns.
    Its object ids are memory addresses, different on every run: each is renamed
    to its order of first appearance (``0000000000000001``, ...), everywhere it
    is used; the render window's id (a count of the process's exports) and its
    ``mtime`` (VTK's modification counter) are 1; the zip entry gets a fixed date.
    """
    scene = json.loads(scene_json.decode("utf-8"))
    scene["scene"]["id"] = 1  # the render window: trame counts the views of the process
    if "mtime" in scene["scene"]:
        scene["scene"]["mtime"] = 1  # VTK's modification counter, process-wide
    text = json.dumps(scene)
    order: dict[str, str] = {}
    text = _SCENE_ID.sub(lambda m: order.setdefault(m.group(1), f"{len(order) + 1:016x}"), text)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr(zipfile.ZipInfo("index.json", date_time=(1980, 1, 1, 0, 0, 0)), text,
                         compress_type=zipfile.ZIP_DEFLATED)
    return buffer.getvalue()


def export_scene_html(plotter, path, title: str | None = None, caption: str | None = None) -> None:
    """pyvista's vtk.js export of ``plotter`` (trame-pyvista), as one HTML file at ``path``.

    The scene is serialised by trame's server, started in this process the
    first time; the page embeds it and vtk.js, and loads nothing from elsewhere.
    Rerunning with the same scene writes the same bytes (:func:`reproducible_scene`).

    Parameters
    ----------
    plotter : pyvista.Plotter
        The scene, before it is closed.
    path : path
        The ``.html`` file to write.
    title : str, optional
        The page's title (its browser tab); default: the viewer's own.
    caption : str, optional
        A line of text over the view's top left corner (what the axes mean, say).

    Raises
    ------
    ImportError
        Where trame-pyvista (a dependency of the harness) is not installed.
    """
    try:
        from trame_vtk.tools.vtksz2html import write_html
    except ImportError as err:
        raise ImportError(f"the surface HTML view needs trame-pyvista ({err}); pip install trame-pyvista") from err
    os.environ.setdefault("VTK_WASM_DIR_OVERRIDE", _empty_wasm_dir())
    with contextlib.redirect_stdout(io.StringIO()):  # trame prints its server's start and the wasm folder
        scene = plotter.trame.export_vtksz(filename=None, format="json")
    page = io.StringIO()
    write_html(reproducible_scene(scene), page)
    text = page.getvalue()
    for remote, local in _OFFLINE.items():
        text = text.replace(remote, local)
    if title is not None:
        text = re.sub(r"<title>.*?</title>", lambda _: f"<title>{html.escape(title)}</title>", text, count=1)
    if caption is not None:
        text = re.sub(r"<body[^>]*>", lambda m: m.group(0) + _CAPTION.format(html.escape(caption)), text, count=1)
    Path(path).write_text(text, encoding="utf-8")


def _empty_wasm_dir() -> str:
    """An empty folder, for trame-vtklocal to take as its WebAssembly build (so that it downloads none)."""
    folder = Path(tempfile.gettempdir()) / "povleaf-no-vtk-wasm"
    folder.mkdir(exist_ok=True)
    return str(folder)

