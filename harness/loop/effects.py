"""The effect library of the closed loop, and the chain that runs it.

A leaf model is: concentrations -> optical depths per wavelength
(:mod:`harness.model.biochemistry`) -> one or two slabs -> a slab engine -> optional
interfaces, detector and instrument.  Each effect is a switchable component with
its own parameters (:data:`EFFECTS`); :func:`simulate` runs the chain.

Slab engines (``engine(params: LeafParams) -> SlabOptics``, :class:`harness.model.result.SlabOptics`:
hemispherical fluxes of index-matched slabs for normal collimated and for diffuse incidence)
---------------------------------------------------------------------------------------------
* :class:`harness.render.slab_table.RenderedSlabTable` -- POV-Ray's successive
  orders rendered once on a table at one g (``python -m harness loop``'s default).
* :class:`harness.physics.slab_table.AddingDoublingTable` -- tabulated exact
  adding-doubling; the default here (``engine=None``) is such tables at the g
  nodes interpolated in g (:mod:`harness.physics.asymmetry_interpolation`);
  :func:`harness.physics.slab_table.adding_doubling_optics` the same solver slab by slab.
* :func:`harness.physics.single_scattering.single_scattering_optics` -- first order
  only: the "multiple scattering off" position of the multiple-scattering switch.
* :class:`harness.render.slab_table.PovraySlabModel` -- POV-Ray renders slab by slab,
  for verifying a fitted leaf at a handful of wavelengths.

Effects (each off unless switched on)
-------------------------------------
``multiple_scattering``  (no parameters) -- all orders (the engine: POV-Ray's
    rendered table or adding-doubling) instead of the first.
``sphere_detection``  (no parameters) -- the detector counts the unscattered
    beam in T, as an integrating sphere does (ANGERS); off, T is the diffuse part
    only, as POV-Ray's invisible light source makes it.
``surface``  (``alpha_deg``) -- a dielectric interface of refractive index
    n(lambda) (PROSPECT-D's, :mod:`harness.model.prospect_coefficients`) on both faces
    of the slab, combined with the slab by the plate model of PROSPECT
    (:func:`harness.physics.plate.add_interfaces`); the incident beam crosses the
    top face with the transmissivity averaged over a cone of half-width ``alpha_deg``.
``bandpass``  (``fwhm_nm``, ``offset_nm``) -- each measured wavelength lambda_k
    is the model spectrum averaged with a Gaussian of FWHM ``fwhm_nm`` centred
    at ``lambda_k + offset_nm`` (a spectrometer's slit function and a
    wavelength-calibration shift).  Computed on the table's 1 nm grid; at the ends
    of 400-2500 nm the kernel is truncated (``mode="nearest"``).
``dielectric_faces``  (``index_shift``, ``dispersion``) -- exact Fresnel boundaries on
    both faces of the slab: adding-doubling of the slab with faces of index
    ``n(lambda) = n_P(800 nm) + index_shift + dispersion * (n_P(lambda) - n_P(800 nm))``,
    n_P PROSPECT-D's index (:class:`harness.physics.dielectric_slab.DielectricSlabTable`).
    Refraction, internal reflection beyond the critical angle and the angular
    distribution of the light inside are exact for a normal beam, where
    ``surface`` assumes isotropic light at the faces; ``dispersion`` 0 is a
    constant index.  It replaces the slab engine (adding-doubling only) and
    excludes ``surface`` and ``two_layer`` (:data:`EXCLUSIVE`).
``plate_stack``  (``plates``) -- no volume scattering: the leaf is a pile of ``plates``
    compact absorbing plates of index n(lambda) (PROSPECT-D's) separated by air, all
    scattering at their faces (Allen et al. 1970; Stokes' pile formula, real N;
    :func:`harness.physics.plate_stack.plate_stack`), the top face taking the beam over a
    cone of 40 deg as in PROSPECT.  It replaces the slab, so the slab's structure fields
    (:data:`IDLE_FIELDS`) are not fitted with it; it excludes ``surface``,
    ``dielectric_faces`` and ``two_layer``, and needs ``sphere_detection`` (its light
    inside is isotropic: no part of T is the unscattered beam).
``coefficient_blend``  (``prospect5_weight``) -- the specific absorption coefficients and
    n(lambda) are ``(1 - w) * PROSPECT-D's + w * PROSPECT-5's`` (anthocyanins PROSPECT-D's:
    PROSPECT-5 has none; :func:`harness.model.prospect_coefficients.blend`).  The two published
    calibrations differ by more than a spectrometer's noise (n by up to 0.054, chlorophyll's K
    by a median 13%), so which one a leaf follows is fitted, not assumed; ``w`` 0 is
    PROSPECT-D's table unchanged.  Every other effect then reads the blended table.
``two_layer``  (``absorption_share``, ``scattering_share``) -- the leaf is two
    slabs (palisade above, spongy below): the upper one holds those fractions of
    tau_a and tau_s, the lower the rest, combined by flux adding
    (:func:`harness.physics.plate.add_layers`).  Light between the layers is treated
    as diffuse (the two-stream assumption), so two equal halves differ from the
    single slab by the angular shape of the light between them (measured in
    tests/test_effects.py).

All R and T are unitless fractions of the incident flux.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np
from scipy.ndimage import gaussian_filter1d

from harness.model.biochemistry import DEPTH_FIELDS, LeafBiochemistry, optical_depths, slab_from_depths
from harness.model.params import LeafParams
from harness.model.prospect_coefficients import ProspectCoefficients, blend, read_prospect_5, read_prospect_d
from harness.model.result import SlabOptics
from harness.physics.plate import Body, add_interfaces, add_layers
from harness.physics.plate_stack import plate_stack
from harness.physics.single_scattering import single_scattering_optics
from harness.physics.dielectric_slab import DielectricSlabTable
from harness.physics.slab_table import AddingDoublingTable
from harness.physics.asymmetry_interpolation import G_NODES, AsymmetryInterpolated

__all__ = ["EFFECTS", "EXCLUSIVE", "FACES_STAGE_PARAMETERS", "HELD_PARAMETERS", "IDLE_FIELDS",
           "INSTRUMENT_STAGE_PARAMETERS", "REQUIRES", "TABLE_STAGE_PARAMETERS", "ChainStages", "Effect", "Simulation",
           "bandpass", "blend_derivative", "coefficient_table", "compatible", "detected_on_grid",
           "dielectric_faces_index", "effect_parameters", "fitted_fields", "instrument", "rerun_chain", "run_chain",
           "simulate"]


def bandpass(spectrum: np.ndarray, grid_nm: np.ndarray, wavelength_nm: np.ndarray,
             fwhm_nm: float, offset_nm: float) -> np.ndarray:
    """Gaussian slit function of FWHM ``fwhm_nm`` centred at lambda + ``offset_nm``.

    ``spectrum`` is on the uniform ``grid_nm`` along its last axis (one spectrum, or a stack of
    them: each row gets the same numbers as on its own, in one filter call); returns values at
    ``wavelength_nm``.
    """
    step = float(grid_nm[1] - grid_nm[0])
    sigma = fwhm_nm / (2.0 * np.sqrt(2.0 * np.log(2.0))) / step
    smooth = gaussian_filter1d(spectrum, sigma, axis=-1, mode="nearest", truncate=5.0) if sigma > 1e-3 else spectrum
    at = np.asarray(wavelength_nm) + offset_nm
    if np.ndim(smooth) == 1:
        return np.interp(at, grid_nm, smooth)
    return np.stack([np.interp(at, grid_nm, row) for row in smooth])


# --------------------------------------------------------------------------- the effect library


@dataclass(frozen=True)
class Effect:
    """One switchable effect: its parameters with defaults, bounds and typical scales."""

    name: str
    description: str
    defaults: Mapping[str, float] = field(default_factory=dict)
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    scales: Mapping[str, float] = field(default_factory=dict)

    @property
    def parameters(self) -> tuple[str, ...]:
        return tuple(self.defaults)


EFFECTS: Mapping[str, Effect] = MappingProxyType({
    "multiple_scattering": Effect(
        "multiple_scattering", "all orders of scattering (adding-doubling) instead of the first"),
    "sphere_detection": Effect(
        "sphere_detection", "the detector counts the unscattered beam in T (integrating sphere)"),
    "surface": Effect(
        "surface", "Fresnel interfaces of index n_scale * n(lambda) on both faces (PROSPECT's plate model)",
        {"alpha_deg": 40.0, "n_scale": 1.0}, {"alpha_deg": (5.0, 89.0), "n_scale": (0.85, 1.15)},
        {"alpha_deg": 20.0, "n_scale": 0.05}),
    "bandpass": Effect(
        "bandpass", "Gaussian instrument bandpass and wavelength offset",
        {"fwhm_nm": 3.0, "offset_nm": 0.0}, {"fwhm_nm": (0.05, 40.0), "offset_nm": (-10.0, 10.0)},
        {"fwhm_nm": 5.0, "offset_nm": 2.0}),
    "dielectric_faces": Effect(
        "dielectric_faces", "exact Fresnel boundaries on both faces (adding-doubling with the faces' index)",
        {"index_shift": 0.0, "dispersion": 1.0}, {"index_shift": (-0.3, 0.3), "dispersion": (0.0, 2.0)},
        {"index_shift": 0.05, "dispersion": 0.5}),
    "plate_stack": Effect(
        "plate_stack", "a pile of N absorbing plates separated by air, no volume scattering (PROSPECT's structure)",
        {"plates": 1.5}, {"plates": (1.0, 4.0)}, {"plates": 0.5}),
    "coefficient_blend": Effect(
        "coefficient_blend", "specific absorption coefficients and index blended between PROSPECT-D's and PROSPECT-5's",
        {"prospect5_weight": 0.5}, {"prospect5_weight": (0.0, 1.0)}, {"prospect5_weight": 0.3}),
    "two_layer": Effect(
        "two_layer", "two slabs with different shares of absorption and scattering (leaf asymmetry)",
        {"absorption_share": 0.5, "scattering_share": 0.5},
        {"absorption_share": (0.02, 0.98), "scattering_share": (0.02, 0.98)},
        {"absorption_share": 0.2, "scattering_share": 0.2}),
})


#: Effect parameters a fit holds at their defaults unless its ``free`` names them
#: (:func:`harness.loop.closed_loop.fit_leaf`): the surface's index scale is 1 (PROSPECT-D's
#: n(lambda)) for the declared model, free in the adaptive one.
HELD_PARAMETERS = frozenset({"surface.n_scale"})


#: Pairs of effects that cannot be on together: the exact faces are solved with a single slab,
#: and the plate pile has its own faces and no slab.
EXCLUSIVE = frozenset({frozenset({"dielectric_faces", "surface"}), frozenset({"dielectric_faces", "two_layer"}),
                       frozenset({"plate_stack", "surface"}), frozenset({"plate_stack", "dielectric_faces"}),
                       frozenset({"plate_stack", "two_layer"})})
#: Effects that need another switched on.
REQUIRES = MappingProxyType({"plate_stack": frozenset({"sphere_detection"})})
#: Leaf fields an effect leaves without influence on R and T (a fit holds them).
IDLE_FIELDS = MappingProxyType({"plate_stack": frozenset({"scattering", "scattering_exponent", "g"})})
#: Half-width of the cone of incidence on the plate pile's top face, degrees (PROSPECT's).
PLATE_ALPHA_DEG = 40.0

#: Wavelength at which ``dielectric_faces.index_shift`` is read (nm).
FACES_REFERENCE_NM = 800.0


def compatible(effects) -> bool:
    """Whether ``effects`` can be switched on together (:data:`EXCLUSIVE`, :data:`REQUIRES`)."""
    names = set(effects)
    return (not any(pair <= names for pair in EXCLUSIVE)
            and all(REQUIRES[e] <= names for e in names if e in REQUIRES))


def fitted_fields(free, effects) -> tuple[str, ...]:
    """The leaf fields of ``free`` that change R and T with ``effects`` on (:data:`IDLE_FIELDS`)."""
    idle = set().union(*(IDLE_FIELDS.get(e, ()) for e in effects))
    return tuple(f for f in free if f not in idle)


def faces_index(refractive_index: np.ndarray, reference_index: float, index_shift: float,
                dispersion: float) -> np.ndarray:
    """The faces' index ``n_ref + index_shift + dispersion * (n - n_ref)`` (unitless)."""
    return reference_index + index_shift + dispersion * (np.asarray(refractive_index) - reference_index)


def dielectric_faces_index(refractive_index: np.ndarray, table: ProspectCoefficients,
                           values: Mapping[str, float]) -> np.ndarray:
    """The ``dielectric_faces`` effect's index at wavelengths of index ``refractive_index``:
    :func:`faces_index` about ``table``'s n at :data:`FACES_REFERENCE_NM` (unitless)."""
    reference = float(np.interp(FACES_REFERENCE_NM, table.wavelength_nm, table.refractive_index))
    return faces_index(refractive_index, reference, values["dielectric_faces.index_shift"],
                       values["dielectric_faces.dispersion"])


def coefficient_table(table: ProspectCoefficients, effects, values: Mapping[str, float]) -> ProspectCoefficients:
    """The coefficients the chain reads: ``table``, blended with PROSPECT-5's when
    ``coefficient_blend`` is on (``values``: every switched-on parameter)."""
    if "coefficient_blend" not in effects:
        return table
    return blend(table, read_prospect_5(), values["coefficient_blend.prospect5_weight"])


def effect_parameters(effects) -> dict[str, float]:
    """Default parameters of the switched-on ``effects``, keyed ``effect.parameter``."""
    out = {}
    for name in effects:
        if name not in EFFECTS:
            raise ValueError(f"unknown effect {name!r}; known: {sorted(EFFECTS)}")
        for p, v in EFFECTS[name].defaults.items():
            out[f"{name}.{p}"] = v
    return out


@dataclass(frozen=True)
class Simulation:
    """Modelled R and T at the requested wavelengths (unitless) and what made them."""

    wavelength_nm: np.ndarray
    reflectance: np.ndarray
    transmittance: np.ndarray
    effects: tuple[str, ...]


def simulate(
    leaf: LeafBiochemistry,
    wavelength_nm,
    effects=(),
    effect_params: Mapping[str, float] | None = None,
    *,
    engine: Callable[[LeafParams], SlabOptics] | None = None,
    coefficients: ProspectCoefficients | None = None,
) -> Simulation:
    """R and T of ``leaf`` at ``wavelength_nm`` with the switched-on ``effects``.

    ``effect_params``: ``{"effect.parameter": value}``, defaults from :data:`EFFECTS`.
    ``engine``: the multiple-scattering slab model, used when ``multiple_scattering``
    is on (default: :class:`harness.physics.slab_table.AddingDoublingTable` at the
    :data:`harness.physics.asymmetry_interpolation.G_NODES`, interpolated in g; or
    :class:`harness.render.slab_table.RenderedSlabTable`, :class:`harness.render.slab_table.PovraySlabModel`);
    with it off the slab is :func:`harness.physics.single_scattering.single_scattering_optics`.
    """
    return run_chain(leaf, wavelength_nm, effects, effect_params, engine=engine,
                     coefficients=coefficients).simulation


@dataclass(frozen=True)
class ChainStages:
    """One run of :func:`simulate`'s chain, kept stage by stage.

    A Jacobian (:mod:`harness.loop.jacobian`) reruns only the stages a parameter reaches
    (:func:`rerun_chain`).  ``coefficients``: the table as given; ``table``: the one the
    chain reads (:func:`coefficient_table`); ``sub``: it on the chain's wavelength grid
    (``sub.wavelength_nm``: the requested wavelengths, or the 1 nm grid around them with
    ``bandpass``); ``tau_a``, ``tau_s``: the optical depths there (unitless); ``body``: the
    index-matched slab(s) before the faces (None for ``plate_stack`` and ``dielectric_faces``,
    which have no separate faces stage); ``optics``: (R, T, unscattered T) on the grid before
    the detector and the instrument; ``simulation``: what :func:`simulate` returns.
    """

    leaf: LeafBiochemistry
    effects: tuple[str, ...]
    values: Mapping[str, float]
    engine: Callable | None
    coefficients: ProspectCoefficients
    table: ProspectCoefficients
    sub: ProspectCoefficients
    tau_a: np.ndarray
    tau_s: np.ndarray
    body: Body | None
    optics: tuple[np.ndarray, np.ndarray, np.ndarray]
    simulation: Simulation


#: Stages of the chain (:func:`rerun_chain`): the effect parameters that change the coefficient
#: table; those that reach only the faces of the index-matched slab chain, and those that reach
#: only the instrument.  The leaf's :data:`harness.model.biochemistry.DEPTH_FIELDS` reach it at
#: the optical depths; every other leaf field (g, thickness) and effect parameter at the slab.
TABLE_STAGE_PARAMETERS = frozenset({"coefficient_blend.prospect5_weight"})
FACES_STAGE_PARAMETERS = frozenset({"surface.alpha_deg", "surface.n_scale"})
INSTRUMENT_STAGE_PARAMETERS = frozenset({"bandpass.fwhm_nm", "bandpass.offset_nm"})


def run_chain(leaf: LeafBiochemistry, wavelength_nm, effects=(), effect_params: Mapping[str, float] | None = None,
              *, engine: Callable | None = None, coefficients: ProspectCoefficients | None = None) -> ChainStages:
    """:func:`simulate`, returning every stage (:class:`ChainStages`); the same arguments."""
    effects = tuple(effects)
    if not compatible(effects):
        raise ValueError(f"effects {sorted(effects)} cannot be on together: "
                         f"excluded pairs {[sorted(p) for p in EXCLUSIVE if p <= set(effects)]}, "
                         f"missing {[f'{sorted(REQUIRES[e])} for {e}' for e in effects if not REQUIRES.get(e, set()) <= set(effects)]}")
    values = effect_parameters(effects)
    for key, value in (effect_params or {}).items():
        if key not in values:
            raise ValueError(f"parameter {key!r} belongs to no switched-on effect ({sorted(values)})")
        values[key] = float(value)
    coefficients = coefficients or read_prospect_d()
    table = coefficient_table(coefficients, effects, values)
    wl = np.asarray(wavelength_nm, dtype=float)
    if "bandpass" in effects:  # the 1 nm grid around the requested wavelengths
        sub = _subtable(table, _bandpass_grid(table, wl, values))
    else:  # the requested wavelengths only (coefficients interpolated linearly between nm)
        sub = table.at(wl)
    tau_a, tau_s = optical_depths(leaf, sub)
    return _from_depths(leaf, wl, effects, MappingProxyType(values), engine, coefficients, table, sub, tau_a, tau_s)


def rerun_chain(stages: ChainStages, *, leaf: LeafBiochemistry | None = None,
                effect_params: Mapping[str, float] | None = None, depths=None, index=None) -> ChainStages:
    """``stages`` with a changed ``leaf``, changed effect parameters, changed optical depths
    ``depths = (tau_a, tau_s)`` or a changed refractive ``index`` on the chain's grid, rerun
    from the first stage they reach.

    The blend's weight (:data:`TABLE_STAGE_PARAMETERS`) reruns the whole chain, and so does a
    bandpass that needs a wider grid; new concentrations or scattering (``DEPTH_FIELDS``)
    rerun it from the optical depths; new depths, g and the slab's effect parameters from the
    slab; a new index and the surface's parameters from the faces (the pile of plates, whose
    faces are its slab, from the slab); the bandpass's only the instrument.  Each gives the same
    numbers as :func:`run_chain` with those inputs (a new index: with a table of that index).
    """
    if index is not None:
        if leaf is not None or effect_params or depths is not None:
            raise ValueError("a new index is rerun alone")
        if "dielectric_faces" in stages.effects:  # its index also reads the table's n at 800 nm
            raise ValueError("dielectric_faces reads the whole table's index: rerun it with a new table")
        sub = ProspectCoefficients(stages.sub.wavelength_nm, np.asarray(index, dtype=float), stages.sub.specific,
                                   stages.sub.source)
        if stages.body is None:
            return _from_depths(stages.leaf, stages.simulation.wavelength_nm, stages.effects, stages.values,
                                stages.engine, stages.coefficients, stages.table, sub, stages.tau_a, stages.tau_s)
        return _from_optics(stages, sub, stages.values, _faces(stages.body, sub, stages.values, stages.effects))
    values = dict(stages.values)
    for key, value in (effect_params or {}).items():
        if key not in values:  # as run_chain refuses it
            raise ValueError(f"parameter {key!r} belongs to no switched-on effect ({sorted(values)})")
        values[key] = float(value)
    changed = {k for k in values if values[k] != stages.values.get(k)}
    leaf = stages.leaf if leaf is None else leaf
    moved = {f.name for f in fields(LeafBiochemistry) if getattr(leaf, f.name) != getattr(stages.leaf, f.name)}
    wl = stages.simulation.wavelength_nm
    if changed & TABLE_STAGE_PARAMETERS or ("bandpass" in stages.effects and not np.array_equal(
            _bandpass_grid(stages.table, wl, values), _bandpass_grid(stages.table, wl, stages.values))):
        if depths is not None:  # the coefficients, or the grid the kernel needs, change
            raise ValueError(f"new depths cannot be combined with new {sorted(changed & TABLE_STAGE_PARAMETERS)} "
                             "or a bandpass that needs a wider grid")
        return run_chain(leaf, wl, stages.effects, values, engine=stages.engine, coefficients=stages.coefficients)
    values = MappingProxyType(values)
    if moved & DEPTH_FIELDS:
        if depths is not None:
            raise ValueError("give new depths or a new leaf, not both")
        depths = optical_depths(leaf, stages.sub)
    if depths is not None or moved or not changed <= FACES_STAGE_PARAMETERS | INSTRUMENT_STAGE_PARAMETERS or (
            changed & FACES_STAGE_PARAMETERS and stages.body is None):
        tau_a, tau_s = depths if depths is not None else (stages.tau_a, stages.tau_s)
        return _from_depths(leaf, wl, stages.effects, values, stages.engine, stages.coefficients, stages.table,
                            stages.sub, np.asarray(tau_a, dtype=float), np.asarray(tau_s, dtype=float))
    optics = _faces(stages.body, stages.sub, values, stages.effects) if changed & FACES_STAGE_PARAMETERS \
        else stages.optics
    return _from_optics(stages, stages.sub, values, optics)


def _from_optics(stages: ChainStages, sub, values, optics) -> ChainStages:
    """``stages`` with the grid's coefficients ``sub``, ``values`` and the faces' ``optics``, the
    detector and instrument rerun (the slab kept)."""
    return ChainStages(stages.leaf, stages.effects, values, stages.engine, stages.coefficients, stages.table, sub,
                       stages.tau_a, stages.tau_s, stages.body, optics,
                       _detected(optics, sub.wavelength_nm, stages.simulation.wavelength_nm, values, stages.effects))


def _bandpass_grid(table: ProspectCoefficients, wl: np.ndarray, values: Mapping[str, float]) -> np.ndarray:
    """Which of ``table``'s 1 nm rows the bandpass reads: 5 FWHM and the offset beyond each end."""
    margin = 5.0 * values["bandpass.fwhm_nm"] + abs(values["bandpass.offset_nm"]) + 2.0
    return (table.wavelength_nm >= wl.min() - margin) & (table.wavelength_nm <= wl.max() + margin)


def blend_derivative(stages: ChainStages) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """d/dw of the specific absorption coefficients and of n(lambda) on the chain's grid, w the
    ``coefficient_blend`` weight (:func:`harness.model.prospect_coefficients.blend` is linear in
    w: PROSPECT-5's minus PROSPECT-D's; 0 for the constituents it keeps)."""
    base = stages.coefficients
    full = blend(base, read_prospect_5(), 1.0)
    grid = stages.sub.wavelength_nm
    on_grid = lambda a, b: np.interp(grid, base.wavelength_nm, b - a)  # noqa: E731
    return ({name: on_grid(base.specific[name], full.specific[name]) for name in base.specific},
            on_grid(base.refractive_index, full.refractive_index))


def detected_on_grid(stages: ChainStages) -> tuple[np.ndarray, np.ndarray]:
    """(R, T) on the chain's grid after the detector, before the instrument (unitless)."""
    r, t, t_unscattered = stages.optics
    return r, (t if "sphere_detection" in stages.effects else t - t_unscattered)


def instrument(spectrum: np.ndarray, stages: ChainStages) -> np.ndarray:
    """A spectrum on the chain's grid (or a stack of them, the grid along the last axis) seen
    through the chain's instrument at its wavelengths (linear in ``spectrum``: the identity
    without ``bandpass``)."""
    if "bandpass" not in stages.effects:
        return np.asarray(spectrum)
    return bandpass(spectrum, stages.sub.wavelength_nm, stages.simulation.wavelength_nm,
                    stages.values["bandpass.fwhm_nm"], stages.values["bandpass.offset_nm"])


def _from_depths(leaf, wl, effects, values, engine, coefficients, table, sub, tau_a, tau_s) -> ChainStages:
    body = None
    if "plate_stack" in effects:
        stack = plate_stack(tau_a, sub.refractive_index, values["plate_stack.plates"], PLATE_ALPHA_DEG)
        optics = (stack.reflectance, stack.transmittance, stack.unscattered_transmittance)
    elif "dielectric_faces" in effects:
        optics = _dielectric_faces(leaf, tau_a, tau_s, sub, table, values, effects, engine)
    else:
        if "multiple_scattering" not in effects:
            slab_engine = single_scattering_optics
        else:
            slab_engine = engine if engine is not None else _default_engine()
        body = _body(leaf, tau_a, tau_s, values, effects, slab_engine)
        optics = _faces(body, sub, values, effects)
    return ChainStages(leaf, effects, values, engine, coefficients, table, sub, tau_a, tau_s, body, optics,
                       _detected(optics, sub.wavelength_nm, wl, values, effects))


def _detected(optics, grid, wl, values, effects) -> Simulation:
    r, t, t_unscattered = optics
    if "sphere_detection" not in effects:
        t = t - t_unscattered
    if "bandpass" in effects:
        r, t = bandpass(np.stack([r, t]), grid, wl, values["bandpass.fwhm_nm"], values["bandpass.offset_nm"])
    return Simulation(wl, np.asarray(r), np.asarray(t), effects)


def _body(leaf, tau_a, tau_s, values, effects, engine) -> Body:
    """The index-matched slab(s) from ``engine``: one, or two added (``two_layer``)."""
    if "two_layer" in effects:
        fa, fs = values["two_layer.absorption_share"], values["two_layer.scattering_share"]
        top = slab_from_depths(fa * tau_a, fs * tau_s, leaf.g, leaf.thickness)
        low = slab_from_depths((1 - fa) * tau_a, (1 - fs) * tau_s, leaf.g, leaf.thickness)
        both = engine(LeafParams(np.concatenate([top.sigma_a, low.sigma_a]),
                                 np.concatenate([top.sigma_s, low.sigma_s]), leaf.g, leaf.thickness))
        n = tau_a.size
        halves = [SlabOptics(*(getattr(both, a)[s] for a in (
            "reflectance", "transmittance", "unscattered_transmittance", "diffuse_reflectance",
            "diffuse_transmittance"))) for s in (slice(0, n), slice(n, None))]
        return add_layers(Body.from_slab(halves[0]), Body.from_slab(halves[1]))
    return Body.from_slab(engine(slab_from_depths(tau_a, tau_s, leaf.g, leaf.thickness)))


def _faces(body: Body, sub, values, effects):
    """(R, T, unscattered T) of ``body`` with PROSPECT's interfaces when ``surface`` is on."""
    if "surface" in effects:
        return add_interfaces(body, values["surface.n_scale"] * sub.refractive_index, values["surface.alpha_deg"])
    return body.r, body.t_diffuse + body.t_direct, body.t_direct


def _dielectric_faces(leaf, tau_a, tau_s, sub, table, values, effects, engine):
    """(R, T, unscattered T) of the slab with exact faces (:class:`DielectricSlabTable`)."""
    if "multiple_scattering" not in effects:
        raise ValueError("dielectric_faces is a multiple-scattering solution: switch multiple_scattering on")
    if engine is not None:
        raise ValueError("dielectric_faces is solved by adding-doubling (its own slab table); it cannot use "
                         f"another slab engine ({type(engine).__name__})")
    n = dielectric_faces_index(sub.refractive_index, table, values)
    tau = tau_a + tau_s
    albedo = np.divide(tau_s, tau, out=np.zeros_like(tau), where=tau > 0)
    faces = _faces_table()(tau, albedo, float(leaf.g), n)
    return faces.reflectance, faces.transmittance, faces.unscattered_transmittance


@functools.lru_cache(maxsize=1)
def _faces_table() -> DielectricSlabTable:
    return DielectricSlabTable()


@functools.lru_cache(maxsize=1)
def _default_engine() -> AsymmetryInterpolated:
    """Adding-doubling tables at the g nodes, interpolated: any g in [0, 0.95] (g is fitted)."""
    table = AddingDoublingTable()
    return AsymmetryInterpolated({g: table for g in G_NODES})


def _subtable(table: ProspectCoefficients, keep: np.ndarray) -> ProspectCoefficients:
    if keep.all():
        return table
    return ProspectCoefficients(table.wavelength_nm[keep], table.refractive_index[keep],
                                MappingProxyType({k: v[keep] for k, v in table.specific.items()}),
                                table.source)
