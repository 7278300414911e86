"""Fitted leaves as exported scene folders, and those folders rendered again in full.

* :func:`plan_bands` -- the slabs the effect chain (:func:`harness.loop.effects.simulate`)
  evaluates for a leaf at given wavelengths: one band per wavelength, or, with the
  ``bandpass`` effect, the 1 nm grid the slit function averages around each one.
  It asks the chain itself (a recording slab engine), so no band rule is repeated here.
* :func:`export_leaf` -- a fitted leaf into a folder (:func:`harness.scene.export.write_leaf_folder`),
  with the loop's modelled spectrum.
* :func:`render_scene` -- an exported folder's slabs rendered by POV-Ray with every order of
  scattering (:class:`harness.render.slab_table.PovraySlabModel`), then the effects after the
  slab (interfaces, layer adding, sphere, bandpass) applied by the same
  :func:`harness.loop.effects.simulate` the loop fits with.
* :func:`render_scene_geometry` -- the same folder with its faces and layers as POV-Ray geometry
  (:mod:`harness.render.dielectric_orders`), only the instrument applied after the render.
* :func:`fitted_leaf_from_row` -- a leaf of a loop run's ``leaves.csv`` (``added`` and
  ``final_params`` columns, :func:`harness.report.loop.leaf_rows`).
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from harness.loop.effects import EFFECTS, effect_parameters, run_chain, simulate
from harness.loop.runner import BASE_EFFECTS
from harness.model.biochemistry import REFERENCE_WAVELENGTH_NM, LeafBiochemistry
from harness.model.params import LeafParams
from harness.model.prospect_coefficients import ProspectCoefficients, read_prospect_d
from harness.model.result import SlabOptics
from harness.physics.single_scattering import single_scattering_optics
from harness.scene.export import ExportedLeaf, ExportError, SceneBands, read_leaf_folder, write_leaf_folder

__all__ = ["BAND_TOLERANCE", "BandPlan", "DEFAULT_MODEL_ENGINE", "EXAMPLE_LEAF", "GEOMETRY_EFFECTS", "SceneRendering",
           "export_leaf", "fitted_leaf_from_row", "plan_bands", "render_scene", "render_scene_geometry"]

#: Relative difference allowed between a folder's band optical thicknesses and the ones its
#: biochemistry gives now (float rounding of the same sums on another machine is ~1e-16).
BAND_TOLERANCE = 1e-9
#: What makes the modelled spectrum of :func:`export_leaf` when no engine is given.
DEFAULT_MODEL_ENGINE = "adding-doubling tables at the g nodes, interpolated in g (harness.loop.effects default)"
_SLAB_FIELDS = ("reflectance", "transmittance", "unscattered_transmittance", "diffuse_reflectance",
                "diffuse_transmittance")

#: The synthetic leaf of ``results/export-example/`` (no measured data): PROSPECT-D-like
#: concentrations, two layers and the plate-formula surface, as the loop ends most ANGERS leaves.
EXAMPLE_LEAF = {
    "leaf_id": "synthetic-two-layer",
    "leaf": LeafBiochemistry(chlorophyll=35.0, carotenoids=8.0, anthocyanins=1.0, brown=0.05, water=0.012,
                             dry_matter=0.005, scattering=2.5, scattering_exponent=0.2, g=0.5),
    "effects": ("multiple_scattering", "sphere_detection", "surface", "two_layer"),
    "effect_params": {"surface.alpha_deg": 40.0, "surface.n_scale": 1.0, "two_layer.absorption_share": 0.6,
                      "two_layer.scattering_share": 0.4},
}


@dataclass(frozen=True)
class BandPlan:
    """The bands of a leaf and which of them each evaluation of the chain uses.

    ``chunks``: (wavelengths of one :func:`simulate` call, indices of its slab grid into
    ``bands``), in the order the chain asks for them; one call for all wavelengths without
    a bandpass, one per wavelength with it (the same numbers: the slit function only
    reaches 5 FWHM + |offset| + 2 nm around each wavelength, within each call's grid).
    """

    bands: SceneBands
    chunks: tuple[tuple[np.ndarray, np.ndarray], ...]


class _Recorder:
    """A slab engine that keeps what it is asked for (and answers in closed form, unused)."""

    def __init__(self):
        self.params: LeafParams | None = None

    def __call__(self, params: LeafParams) -> SlabOptics:
        if self.params is not None:
            raise RuntimeError("the effect chain asked the slab engine twice in one evaluation")
        self.params = params
        return single_scattering_optics(params)


def _recorded(leaf, wavelength_nm, effects, effect_params, coefficients) -> LeafParams:
    recorder = _Recorder()
    try:
        simulate(leaf, wavelength_nm, effects, effect_params, engine=recorder, coefficients=coefficients)
    except ValueError as err:  # e.g. an effect that solves its own slab, or a parameter of no effect
        raise ExportError(f"this leaf cannot be drawn as media slabs: {err}") from None
    if recorder.params is None:
        raise ExportError("the effect chain asked no slab engine (multiple_scattering off?)")
    return recorder.params


def plan_bands(leaf: LeafBiochemistry, wavelength_nm, effects: Sequence[str],
               effect_params: Mapping[str, float] | None = None, *,
               coefficients: ProspectCoefficients | None = None) -> BandPlan:
    """The slabs :func:`harness.loop.effects.simulate` evaluates for ``leaf`` at ``wavelength_nm``.

    Each band's wavelength comes from a probe leaf run through the same chain: no
    absorption, scattering optical thickness 800 nm / lambda, so the probe's slabs
    name the wavelengths of the leaf's slabs, in the same order.
    """
    effects = tuple(effects)
    if "multiple_scattering" not in effects:
        raise ExportError("only leaves with multiple_scattering can be exported: render-scene renders every "
                          "order of scattering, and a first-order leaf is the closed form")
    wl = np.asarray(wavelength_nm, dtype=float).reshape(-1)
    if wl.size == 0 or not np.all(np.isfinite(wl)) or np.any(np.diff(wl) <= 0):
        raise ExportError("wavelengths must be finite and strictly increasing")
    table = coefficients or read_prospect_d()
    lo, hi = table.wavelength_nm[0], table.wavelength_nm[-1]
    if wl[0] < lo or wl[-1] > hi:
        raise ExportError(f"wavelengths must lie in the coefficient table's {lo:g}-{hi:g} nm")
    params = dict(effect_params or {})
    chunks_wl = [wl[k:k + 1] for k in range(wl.size)] if "bandpass" in effects else [wl]
    if "dielectric_faces" in effects:
        return _faces_plan(leaf, chunks_wl, effects, params, table)
    layers = 2 if "two_layer" in effects else 1
    share = {**effect_parameters(effects), **params}["two_layer.scattering_share"] if layers == 2 else 1.0
    probe = LeafBiochemistry(chlorophyll=0.0, carotenoids=0.0, anthocyanins=0.0, brown=0.0, water=0.0,
                             dry_matter=0.0, scattering=1.0, scattering_exponent=1.0, g=leaf.g,
                             thickness=leaf.thickness)
    candidates = np.union1d(table.wavelength_nm, wl)
    found: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    grids = []
    for chunk in chunks_wl:
        real = _recorded(leaf, chunk, effects, params, table)
        marks = _recorded(probe, chunk, effects, params, table)
        n = len(marks) // layers
        guess = REFERENCE_WAVELENGTH_NM * share / marks.scattering_depth[:n]
        nearest = candidates[np.abs(candidates[None, :] - guess[:, None]).argmin(axis=1)]
        if np.any(np.abs(nearest - guess) > 1e-6 * nearest) or len(real) != n * layers:
            raise ExportError("could not name the wavelengths of the effect chain's slabs")
        a = real.absorption_depth.reshape(layers, n).T
        s = real.scattering_depth.reshape(layers, n).T
        for w, ra, rs in zip(nearest, a, s):
            _add_band(found, w, ra, rs)
        grids.append((chunk, nearest))
    return _plan(leaf, found, grids)


def _add_band(found: dict, wavelength: float, absorption: np.ndarray, scattering: np.ndarray) -> None:
    """Record the band at ``wavelength`` (depths per layer); refused if another call of the chain
    asked for a different slab there."""
    held = found.setdefault(float(wavelength), (absorption, scattering))
    same = (np.allclose(held[0], absorption, rtol=1e-12, atol=0)
            and np.allclose(held[1], scattering, rtol=1e-12, atol=0))
    if not same:
        raise ExportError(f"the chain asked for two different slabs at {wavelength:g} nm")


def _plan(leaf, found: Mapping[float, tuple[np.ndarray, np.ndarray]], grids) -> BandPlan:
    """The plan of bands ``found`` ({wavelength: (absorption depths, scattering depths)}) and of
    ``grids`` ((wavelengths of one call, the band wavelengths it reads), in call order)."""
    order = np.array(sorted(found))
    bands = SceneBands(order, np.array([found[w][0] for w in order]), np.array([found[w][1] for w in order]),
                       leaf.g, leaf.thickness)
    chunks = tuple((chunk, np.searchsorted(order, grid)) for chunk, grid in grids)
    return BandPlan(bands, chunks)


def _faces_plan(leaf, chunks_wl, effects, params, table) -> BandPlan:
    """The bands of a ``dielectric_faces`` leaf: its one slab on the chain's grid.  The chain
    solves that slab with its faces itself (adding-doubling), so there is no slab engine to
    record; its stages hold the grid and the optical depths the faces enclose."""
    found: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    grids = []
    for chunk in chunks_wl:
        try:
            stages = run_chain(leaf, chunk, effects, params, coefficients=table)
        except ValueError as err:
            raise ExportError(f"this leaf cannot be drawn as media slabs: {err}") from None
        grid = stages.sub.wavelength_nm
        for w, ra, rs in zip(grid, stages.tau_a, stages.tau_s):
            _add_band(found, w, np.array([ra]), np.array([rs]))
        grids.append((chunk, grid))
    return _plan(leaf, found, grids)


def export_leaf(folder, leaf_id: str, leaf: LeafBiochemistry, effects: Sequence[str],
                effect_params: Mapping[str, float], wavelength_nm, *, engine: Callable | None = None,
                model_engine: str | None = None, source: str = "", command: str = "") -> list[str]:
    """Write ``leaf``'s scene folder into the existing directory ``folder``; return the names written.

    The modelled spectrum in ``leaf.json`` is :func:`simulate` with ``engine`` (the
    loop's slab engine; default the adding-doubling tables), named by ``model_engine``.
    """
    plan = plan_bands(leaf, wavelength_nm, effects, effect_params)
    sim = simulate(leaf, wavelength_nm, effects, effect_params, engine=engine)
    exported = ExportedLeaf(
        leaf_id=leaf_id, biochemistry=leaf, effects=tuple(effects), effect_params=dict(effect_params),
        wavelength_nm=sim.wavelength_nm, bands=plan.bands, model_r=sim.reflectance, model_t=sim.transmittance,
        model_engine=model_engine or (DEFAULT_MODEL_ENGINE if engine is None else repr(engine)),
        source=source, command=command)
    return write_leaf_folder(folder, exported)


@dataclass(frozen=True)
class SceneRendering:
    """An exported leaf rendered in full: R and T (unitless, hemispherical) at its wavelengths.

    ``leaf``: what the folder holds.  ``slabs``: slabs rendered.  ``seconds``: wall time.
    """

    leaf: ExportedLeaf
    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    slabs: int
    seconds: float

    def model_difference(self) -> tuple[float, float] | None:
        """Largest |rendered - modelled| of R and of T, where ``leaf.json`` holds the model."""
        if self.leaf.model_r is None:
            return None
        return (float(np.max(np.abs(self.reflectance - self.leaf.model_r))),
                float(np.max(np.abs(self.transmittance - self.leaf.model_t))))


class _Replay:
    """A slab engine answering one evaluation of the chain from slabs rendered before."""

    def __init__(self, params: LeafParams, optics: SlabOptics):
        self.params, self.optics = params, optics

    def __call__(self, params: LeafParams) -> SlabOptics:
        if len(params) != len(self.params) or not (
                np.allclose(params.sigma_a, self.params.sigma_a, rtol=BAND_TOLERANCE, atol=0)
                and np.allclose(params.sigma_s, self.params.sigma_s, rtol=BAND_TOLERANCE, atol=0)):
            raise ExportError("the effect chain asked for slabs the scene folder does not hold")
        return self.optics


def _take(optics: SlabOptics, index: np.ndarray) -> SlabOptics:
    return SlabOptics(*(getattr(optics, name)[index] for name in _SLAB_FIELDS))


def render_scene(folder, engine: Callable[[LeafParams], SlabOptics] | None = None) -> SceneRendering:
    """Render an exported folder's bands with every order of scattering, then apply its effects.

    ``engine``: the slab engine the folder's slabs go through, default
    :class:`harness.render.slab_table.PovraySlabModel` (POV-Ray's successive orders
    with an integrating sphere's detector, diffuse-incidence fluxes by adding-doubling).
    The slabs rendered are the folder's own numbers; they must equal what the
    folder's biochemistry gives (within :data:`BAND_TOLERANCE`), or the folder was
    edited and is refused.
    """
    from harness.render.slab_table import PovraySlabModel

    exported, plan = _checked_folder(folder)
    if "dielectric_faces" in exported.effects:
        raise ExportError(f"{folder}: this leaf's faces are exact Fresnel boundaries (dielectric_faces), which no "
                          "formula after an index-matched slab reproduces; render them as POV-Ray geometry: "
                          f"python -m harness render-scene --geometry {folder}")
    held = exported.bands
    engine = engine or PovraySlabModel()
    d = held.thickness
    slabs = LeafParams(held.absorption_depth.T.ravel() / d, held.scattering_depth.T.ravel() / d, held.g, d)
    start = time.perf_counter()
    optics = engine(slabs)
    seconds = time.perf_counter() - start
    n = len(held)
    leaf, r, t = exported.biochemistry, [], []
    for chunk, index in plan.chunks:
        rows = np.concatenate([index + layer * n for layer in range(held.layers)])
        sim = simulate(leaf, chunk, exported.effects, exported.effect_params,
                       engine=_Replay(slabs[rows], _take(optics, rows)))
        r.append(sim.reflectance)
        t.append(sim.transmittance)
    return SceneRendering(exported, exported.wavelength_nm, np.concatenate(r), np.concatenate(t), len(slabs),
                          seconds)


def _checked_folder(folder) -> tuple[ExportedLeaf, BandPlan]:
    """The folder's leaf and its band plan, refused if its bands are not its biochemistry's."""
    exported = read_leaf_folder(folder)
    try:
        plan = plan_bands(exported.biochemistry, exported.wavelength_nm, exported.effects, exported.effect_params)
    except ValueError as err:
        raise ExportError(f"{folder}: {err}") from None
    held, now = exported.bands, plan.bands
    if (held.wavelength_nm.shape != now.wavelength_nm.shape or not np.array_equal(held.wavelength_nm, now.wavelength_nm)
            or not np.allclose(held.absorption_depth, now.absorption_depth, rtol=BAND_TOLERANCE, atol=0)
            or not np.allclose(held.scattering_depth, now.scattering_depth, rtol=BAND_TOLERANCE, atol=0)):
        raise ExportError(f"{folder}: the bands in leaf.json are not the ones its biochemistry and effects give; "
                          "export the leaf again")
    return exported, plan


#: Effects :func:`render_scene_geometry` draws as geometry (faces, layers) or applies after it.
GEOMETRY_EFFECTS = frozenset({"multiple_scattering", "sphere_detection", "surface", "dielectric_faces",
                              "two_layer", "bandpass", "coefficient_blend"})


def render_scene_geometry(folder, quality=None, *, cache=None,
                          coefficients: ProspectCoefficients | None = None) -> SceneRendering:
    """Render an exported folder with its faces and layers as POV-Ray geometry.

    Unlike :func:`render_scene`, which renders index-matched slabs and applies the loop's
    effects after them, here :func:`harness.render.dielectric_orders.dielectric_successive_orders`
    renders each band's leaf whole: ``surface`` becomes two smooth dielectric faces of
    index ``n_scale * n(lambda)`` (PROSPECT-D's n; the plate model's cone half-angle
    ``alpha`` has no counterpart on a smooth face), ``dielectric_faces`` its faces'
    index, ``two_layer`` two stacked layers that POV-Ray carries the light across with
    its angular distribution.  Only the instrument (``bandpass``) acts after the render.
    The difference from the folder's modelled spectrum is then what the loop's analytic
    effects leave out of the same leaf.

    Parameters
    ----------
    folder : path
        An exported leaf folder (:func:`export_leaf`).
    quality : harness.render.multiple_scattering.OrdersQuality, optional
        The orders' discretisation (default: the module's).
    cache : harness.render.cache.RenderCache, optional
    coefficients : ProspectCoefficients, optional
        The table whose n(lambda) the faces take (default PROSPECT-D's, as the loop).

    Returns
    -------
    SceneRendering

    Raises
    ------
    harness.scene.export.ExportError
        For a folder whose bands are not its biochemistry's, and for effects with no
        geometry here (``plate_stack``) or a leaf without ``sphere_detection`` (the
        geometry render is the integrating sphere's).
    """
    from harness.loop.effects import bandpass, coefficient_table, dielectric_faces_index
    from harness.render.dielectric_orders import dielectric_successive_orders
    from harness.render.multiple_scattering import OrdersQuality

    exported, plan = _checked_folder(folder)
    effects, values = exported.effects, {**effect_parameters(exported.effects), **exported.effect_params}
    unknown = set(effects) - GEOMETRY_EFFECTS
    if unknown or "sphere_detection" not in effects:
        raise ExportError(f"{folder}: the geometry render draws {sorted(GEOMETRY_EFFECTS)} and needs "
                          f"sphere_detection; this leaf has {sorted(effects)}")
    held = exported.bands
    table = coefficient_table(coefficients or read_prospect_d(), effects, values)
    n_band = table.at(held.wavelength_nm).refractive_index
    if "surface" in effects:
        index = values["surface.n_scale"] * n_band
    elif "dielectric_faces" in effects:
        index = dielectric_faces_index(n_band, table, values)
    else:
        index = np.ones(len(held))
    d = held.thickness
    layers = [LeafParams(held.absorption_depth[:, k] / d, held.scattering_depth[:, k] / d, held.g, d)
              for k in range(held.layers)]
    start = time.perf_counter()
    result = dielectric_successive_orders(layers[0], index, quality or OrdersQuality(),
                                          lower_layer=layers[1] if held.layers == 2 else None, cache=cache)
    seconds = time.perf_counter() - start
    r, t = [], []
    for chunk, rows in plan.chunks:
        if "bandpass" in effects:
            fwhm, offset = values["bandpass.fwhm_nm"], values["bandpass.offset_nm"]
            r.append(bandpass(result.reflectance[rows], held.wavelength_nm[rows], chunk, fwhm, offset))
            t.append(bandpass(result.transmittance[rows], held.wavelength_nm[rows], chunk, fwhm, offset))
        else:
            r.append(result.reflectance[rows])
            t.append(result.transmittance[rows])
    return SceneRendering(exported, exported.wavelength_nm, np.concatenate(r), np.concatenate(t),
                          len(held) * held.layers, seconds)


# --------------------------------------------------------------------------- a loop run's leaves.csv

_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


def fitted_leaf_from_row(row: Mapping[str, str]) -> tuple[str, LeafBiochemistry, tuple[str, ...], dict[str, float]]:
    """(leaf id, biochemistry, effects, effect parameters) of one ``leaves.csv`` row.

    ``final_params`` holds the biochemistry rounded to 6 decimals and the effect
    parameters to 4; the effects are the loop's base, any other effect whose parameters
    it holds (the free-g model's base adds ``coefficient_blend``), and the ``added`` column.
    """
    try:
        leaf_id, added, text = row["leaf"], row["added"], row["final_params"]
    except KeyError as err:
        raise ExportError(f"leaves.csv lacks the column {err}") from None
    named = tuple(e for e in added.split("+") if e and e != "-")
    bio, params = {}, {}
    for token in text.split():
        key, sep, value = token.partition("=")
        if not sep or not _NUMBER.match(value):
            raise ExportError(f"leaf {leaf_id}: final_params entry {token!r} is not name=number")
        (params if "." in key else bio)[key] = float(value)
    held = tuple(dict.fromkeys(k.split(".")[0] for k in params if k.split(".")[0] not in BASE_EFFECTS + named))
    unknown = sorted(set(held + named) - set(EFFECTS))
    if unknown:
        raise ExportError(f"leaf {leaf_id}: unknown effects {unknown}; known: {sorted(EFFECTS)}")
    effects = BASE_EFFECTS + held + named
    try:
        leaf = LeafBiochemistry(**bio)
    except (TypeError, ValueError) as err:
        raise ExportError(f"leaf {leaf_id}: {err}") from None
    return leaf_id, leaf, effects, params
