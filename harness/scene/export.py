"""A fitted leaf as a self-contained POV-Ray scene folder, and its reader.

:func:`write_leaf_folder` writes, into a given folder, everything a user needs to
render the leaf with a plain ``povray leaf.ini`` and nothing outside it: the scene
``leaf.pov`` (``povscenes/export/exported_leaf.pov``), the includes it uses (copied from
``povscenes/`` and ``povscenes/export/``), ``bands.inc`` (the optical thicknesses of every wavelength band as
``#declare`` numbers, one band per animation frame), ``leaf.ini``, ``leaf.json``
(the parameters, machine-readable) and ``README.md`` (what each file is, which
effects are inside the scene and which the harness applies after rendering).
:func:`read_leaf_folder` reads ``leaf.json`` back, validated.

Which bands a leaf needs (the wavelengths, or the 1 nm grid a bandpass averages)
is the effect chain's business (:mod:`harness.loop.scene_render`); this module only
writes numbers that passed :class:`harness.model.params.LeafParams`, formatted by
:func:`harness.scene.batch.number` (round-trip exact), never text.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from harness.model.biochemistry import LeafBiochemistry
from harness.model.params import LeafParams, ParameterError
from harness.scene.batch import SCENE_DIR, number

__all__ = [
    "EXPORT_FORMAT",
    "ExportError",
    "ExportedLeaf",
    "SceneBands",
    "bands_include",
    "image_size",
    "ini_text",
    "read_leaf_folder",
    "readme_text",
    "scene_files",
    "write_leaf_folder",
]

#: ``leaf.json``'s format name and version.
EXPORT_FORMAT = ("povleaf exported leaf", 1)
#: Sub-folder of ``povscenes/`` with the scene files only exports use (outside the render cache's
#: scene digest, :func:`harness.scene.batch.scene_files_digest`, which reads ``povscenes/*`` only).
EXPORT_SCENES = "export"
#: Scene template copied as ``leaf.pov``.
SCENE_TEMPLATE = "exported_leaf.pov"
_EXPORT_ONLY = ("leaf_two_layer.inc", "distant_sun.inc")
_COMMON_INCLUDES = ("leaf_slab.inc", "leaf_two_layer.inc", "sun.inc", "distant_sun.inc", "white_reflector.inc",
                    "white_transmitter.inc", "nadir_detector.inc")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,99}$")
_EFFECT = re.compile(r"^[a-z][a-z_]*$")
_PARAMETER = re.compile(r"^[a-z][a-z_]*\.[a-z][a-z0-9_]*$")  # e.g. coefficient_blend.prospect5_weight


class ExportError(ValueError):
    """A leaf cannot be exported, or an exported folder cannot be read."""


@dataclass(frozen=True)
class SceneBands:
    """The slabs a scene holds, one band per wavelength.

    Attributes
    ----------
    wavelength_nm : ndarray, shape (n,)
        Band wavelengths, nm, strictly increasing.
    absorption_depth, scattering_depth : ndarray, shape (n, layers)
        Optical thickness of each layer (column 0 the upper layer, 1 the lower), unitless.
    g : float
        Henyey-Greenstein asymmetry of every layer, unitless.
    thickness : float
        Thickness of each layer in the leaf model's length unit (the scene draws a
        layer at unit thickness with coefficients sigma * thickness).
    """

    wavelength_nm: np.ndarray
    absorption_depth: np.ndarray
    scattering_depth: np.ndarray
    g: float
    thickness: float = 1.0

    def __post_init__(self):
        wl = _finite("band wavelength_nm", self.wavelength_nm).reshape(-1)
        a = _finite("absorption_depth", self.absorption_depth)
        s = _finite("scattering_depth", self.scattering_depth)
        if a.ndim == 1:
            a, s = a[:, None], s.reshape(-1, 1)
        if wl.size == 0:
            raise ExportError("a scene needs at least one band")
        if a.shape != (wl.size, a.shape[1]) or s.shape != a.shape or a.shape[1] not in (1, 2):
            raise ExportError(f"band arrays must be (bands, 1 or 2 layers) for {wl.size} bands; got "
                              f"{a.shape} and {s.shape}")
        if np.any(wl <= 0) or np.any(np.diff(wl) <= 0):
            raise ExportError("band wavelengths must be positive and strictly increasing")
        d = float(self.thickness)
        try:  # the scene's numbers pass the same checks as every other slab
            LeafParams(a.ravel() / d, s.ravel() / d, float(self.g), d)
        except ParameterError as err:
            raise ExportError(f"band slabs: {err}") from err
        for name, value in (("wavelength_nm", wl), ("absorption_depth", a), ("scattering_depth", s)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "g", float(self.g))
        object.__setattr__(self, "thickness", d)

    @property
    def layers(self) -> int:
        return self.absorption_depth.shape[1]

    def __len__(self) -> int:
        return self.wavelength_nm.size


@dataclass(frozen=True)
class ExportedLeaf:
    """Everything an exported folder holds about one fitted leaf.

    Attributes
    ----------
    leaf_id : str
        The leaf's name (letters, digits, ``_.+-``).
    biochemistry : LeafBiochemistry
        Fitted concentrations and structure.
    effects : tuple of str
        Switched-on effects of :mod:`harness.loop.effects`.
    effect_params : mapping
        ``{"effect.parameter": value}`` (units in :data:`harness.loop.effects.EFFECTS`).
    wavelength_nm : ndarray
        Wavelengths of the modelled spectrum, nm.
    bands : SceneBands
        The slabs the scene renders (a band per wavelength, or the 1 nm grid a bandpass needs).
    model_r, model_t : ndarray or None
        The loop's modelled R and T at ``wavelength_nm`` (unitless), if known.
    model_engine : str
        The slab engine that made ``model_r``/``model_t``.
    source : str
        Where the leaf came from (README and leaf.json only, never the scene).
    command : str
        The command that wrote the folder.
    """

    leaf_id: str
    biochemistry: LeafBiochemistry
    effects: tuple[str, ...]
    effect_params: Mapping[str, float]
    wavelength_nm: np.ndarray
    bands: SceneBands
    model_r: np.ndarray | None = None
    model_t: np.ndarray | None = None
    model_engine: str = ""
    source: str = ""
    command: str = ""

    def __post_init__(self):
        if not isinstance(self.leaf_id, str) or not _NAME.match(self.leaf_id):
            raise ExportError(f"leaf id {self.leaf_id!r} must be 1-100 letters, digits or _.+-")
        if not isinstance(self.biochemistry, LeafBiochemistry):
            raise ExportError("biochemistry must be a LeafBiochemistry")
        effects = tuple(self.effects)
        for e in effects:
            if not isinstance(e, str) or not _EFFECT.match(e):
                raise ExportError(f"effect name {e!r} is not a plain lower-case name")
        params = {}
        for key, value in dict(self.effect_params).items():
            if not isinstance(key, str) or not _PARAMETER.match(key) or key.split(".")[0] not in effects:
                raise ExportError(f"effect parameter {key!r} is not 'effect.parameter' of a switched-on effect")
            params[key] = float(_finite(f"effect parameter {key}", value))
        wl = _finite("wavelength_nm", self.wavelength_nm).reshape(-1)
        if wl.size == 0 or np.any(np.diff(wl) <= 0):
            raise ExportError("wavelength_nm must be a non-empty, strictly increasing list")
        for name in ("model_r", "model_t"):
            value = getattr(self, name)
            if value is not None:
                value = _finite(name, value).reshape(-1)
                if value.shape != wl.shape:
                    raise ExportError(f"{name} has {value.size} values for {wl.size} wavelengths")
                object.__setattr__(self, name, value)
        if (self.model_r is None) != (self.model_t is None):
            raise ExportError("give both model_r and model_t, or neither")
        if self.bands.g != self.biochemistry.g or self.bands.thickness != self.biochemistry.thickness:
            raise ExportError("the bands' g and thickness must be the leaf's")
        if (self.bands.layers == 2) != ("two_layer" in effects):
            raise ExportError("a two_layer leaf has two layers per band, any other leaf one")
        object.__setattr__(self, "effects", effects)
        object.__setattr__(self, "effect_params", dict(sorted(params.items())))
        object.__setattr__(self, "wavelength_nm", wl)


def _finite(name: str, value) -> np.ndarray:
    """A float array of real, finite numbers, or an ExportError naming ``name``."""
    if isinstance(value, (str, bytes, bool)):
        raise ExportError(f"{name} must be numbers, got {value!r}")
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ExportError(f"{name} must be numbers: {err}") from None
    flat = np.asarray(value, dtype=object).reshape(-1)
    if any(isinstance(v, (str, bytes, bool, np.bool_)) for v in flat):
        raise ExportError(f"{name} must be numbers, got {value!r}")
    if not np.all(np.isfinite(array)):
        raise ExportError(f"{name} must be finite, got {value!r}")
    return array


# --------------------------------------------------------------------------- scene text


def image_size() -> tuple[int, int]:
    """(width, height) of every frame: the leaf and the two whites, seen from above and below."""
    return 6, 1


def scene_files() -> tuple[str, ...]:
    """The includes ``leaf.pov`` may read (all copied, whichever the leaf's layers use)."""
    return _COMMON_INCLUDES


def bands_include(bands: SceneBands, leaf_id: str) -> str:
    """Text of ``bands.inc``: ``#declare`` lines of validated numbers, a comment on each."""
    n, layers = len(bands), bands.layers
    lines = [
        f"// bands.inc -- leaf {leaf_id}: the optical thicknesses of every wavelength band,",
        "// written by harness.scene.export from validated numbers.  Band k (1-based) is",
        "// animation frame k of leaf.ini; array index k - 1.  Layer 0 is the upper (lit)",
        "// layer, layer 1 the lower one (two-layer leaves only).",
        f"#declare BandCount = {n};  // wavelength bands (frames)",
        f"#declare LayerCount = {layers};  // slabs stacked in the leaf",
        f"#declare Asymmetry = {number(bands.g)};  // Henyey-Greenstein mean scattering cosine g, unitless",
        f"#declare LayerThickness = {number(bands.thickness)};  // model length unit; drawn at unit thickness",
        f"#declare BandWavelength = array[{n}] {{  // nm",
        ",\n".join("  " + number(w) for w in bands.wavelength_nm),
        "};",
    ]
    for name, values, what in (("AbsorptionDepth", bands.absorption_depth, "absorption"),
                               ("ScatteringDepth", bands.scattering_depth, "scattering")):
        lines.append(f"#declare {name} = array[{n}][{layers}] {{  // {what} optical thickness sigma * d, unitless")
        lines.append(",\n".join("  {" + ", ".join(number(v) for v in row) + f"}}  // {number(w)} nm"
                                for row, w in zip(values, bands.wavelength_nm)))
        lines.append("};")
    return "\n".join(lines) + "\n"


def ini_text(bands: SceneBands) -> str:
    """Text of ``leaf.ini``: every band as one animation frame, EXR output."""
    width, height = image_size()
    return "\n".join([
        "; leaf.ini -- render every wavelength band of this leaf: povray leaf.ini",
        "; (one frame per band: leaf<k>.exr; one band only: povray leaf.ini +KFI<k> +KFF<k>)",
        "Input_File_Name=leaf.pov",
        "Output_File_Name=leaf.exr",
        "Output_File_Type=E        ; OpenEXR, half floats: linear values",
        f"Width={width}                   ; pixel 0/1: leaf from above/below; 2: white reflector; 5: white transmitter",
        f"Height={height}",
        "Antialias=Off             ; one ray per detector face",
        "Display=Off",
        "Pause_When_Done=Off",
        "Initial_Frame=1           ; the same as +KFI1",
        f"Final_Frame={len(bands)}            ; the same as +KFF{len(bands)}: one frame per band",
        "",
    ])


# --------------------------------------------------------------------------- the folder


def write_leaf_folder(folder, leaf: ExportedLeaf, scene_dir: Path = SCENE_DIR) -> list[str]:
    """Write ``leaf``'s scene folder into the existing directory ``folder``; return the names written.

    Nothing in the folder refers to a file outside it.  Files of an earlier export
    with the same names are replaced; nothing else in ``folder`` is touched.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ExportError(f"{folder}: not a directory")
    copies = scene_files()
    sources = {"leaf.pov": scene_dir / EXPORT_SCENES / SCENE_TEMPLATE}
    sources.update({name: scene_dir / (EXPORT_SCENES if name in _EXPORT_ONLY else "") / name for name in copies})
    for path in sources.values():
        if not path.is_file():
            raise ExportError(f"scene file {path} not found")
    for name, path in sources.items():
        shutil.copyfile(path, folder / name)
    (folder / "bands.inc").write_text(bands_include(leaf.bands, leaf.leaf_id))
    (folder / "leaf.ini").write_text(ini_text(leaf.bands))
    (folder / "leaf.json").write_text(json.dumps(_json_record(leaf), indent=1, allow_nan=False) + "\n")
    (folder / "README.md").write_text(readme_text(leaf))
    return ["leaf.pov", *copies, "bands.inc", "leaf.ini", "leaf.json", "README.md"]


def _json_record(leaf: ExportedLeaf) -> dict:
    b = leaf.bands
    record = {
        "format": EXPORT_FORMAT[0],
        "format_version": EXPORT_FORMAT[1],
        "leaf": leaf.leaf_id,
        "source": leaf.source,
        "made_by": leaf.command,
        "biochemistry": leaf.biochemistry.as_dict(),
        "effects": list(leaf.effects),
        "effect_parameters": dict(leaf.effect_params),
        "wavelength_nm": leaf.wavelength_nm.tolist(),
        "scene": {
            "layers": b.layers,
            "layer_order": ["upper", "lower"][: b.layers],
            "g": b.g,
            "thickness": b.thickness,
            "bands": {"wavelength_nm": b.wavelength_nm.tolist(), "absorption_depth": b.absorption_depth.tolist(),
                      "scattering_depth": b.scattering_depth.tolist()},
        },
    }
    if leaf.model_r is not None:
        record["model"] = {"engine": leaf.model_engine, "reflectance": leaf.model_r.tolist(),
                           "transmittance": leaf.model_t.tolist()}
    return record


def read_leaf_folder(folder) -> ExportedLeaf:
    """The :class:`ExportedLeaf` of an exported folder's ``leaf.json``, validated."""
    path = Path(folder) / "leaf.json"
    if not Path(folder).is_dir():
        raise ExportError(f"{folder}: not a directory")
    if not path.is_file():
        raise ExportError(f"{folder}: no leaf.json here (not an exported leaf folder)")
    try:
        data = json.loads(path.read_text(), parse_constant=_refuse_constant)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ExportError(f"{path}: not valid JSON ({err})") from None
    except ValueError as err:
        raise ExportError(f"{path}: {err}") from None
    if not isinstance(data, dict) or (data.get("format"), data.get("format_version")) != EXPORT_FORMAT:
        raise ExportError(f"{path}: not a {EXPORT_FORMAT[0]!r} version {EXPORT_FORMAT[1]} file")
    try:
        scene = data["scene"]
        bands = scene["bands"]
        bio = data["biochemistry"]
        if not isinstance(bio, dict):
            raise ExportError("biochemistry must be an object")
        for key, value in bio.items():
            _finite(f"biochemistry {key}", value)
        try:
            biochemistry = LeafBiochemistry(**bio)
        except (TypeError, ValueError) as err:
            raise ExportError(f"biochemistry: {err}") from None
        model = data.get("model")
        leaf = ExportedLeaf(
            leaf_id=data["leaf"], biochemistry=biochemistry, effects=tuple(data["effects"]),
            effect_params=data["effect_parameters"], wavelength_nm=data["wavelength_nm"],
            bands=SceneBands(bands["wavelength_nm"], bands["absorption_depth"], bands["scattering_depth"],
                             _finite("scene g", scene["g"]).item(), _finite("scene thickness", scene["thickness"]).item()),
            model_r=model["reflectance"] if model else None, model_t=model["transmittance"] if model else None,
            model_engine=str(model.get("engine", "")) if model else "", source=str(data.get("source", "")),
            command=str(data.get("made_by", "")))
    except KeyError as err:
        raise ExportError(f"{path}: missing field {err}") from None
    except (TypeError, AttributeError) as err:
        raise ExportError(f"{path}: malformed ({err})") from None
    except ExportError as err:
        raise ExportError(f"{path}: {err}") from None
    return leaf


def _refuse_constant(name: str):
    raise ValueError(f"non-finite number {name} in leaf.json")


# --------------------------------------------------------------------------- README


_EFFECT_PLACES = {
    "multiple_scattering": (
        "after", "all orders of scattering: POV-Ray's media scatter once, so `leaf.pov` renders the first order; "
        "`python -m harness render-scene` renders every order with POV-Ray (successive orders, "
        "`povscenes/ms_transport.pov` of the harness) for each band's slab(s) and an integrating sphere's "
        "detector; the diffuse-incidence fluxes the interfaces and the layer adding need come from "
        "adding-doubling"),
    "sphere_detection": (
        "after", "the integrating sphere counts the unscattered beam in T; in the scene the sun is a light "
        "source, which camera rays never see, so the image's T is the scattered part only"),
    "surface": (
        "after", "the leaf's two faces as dielectric interfaces of index n_scale * n(lambda) (PROSPECT-D's n), "
        "incidence averaged over a cone of half-width alpha_deg: PROSPECT's plate formulas (Allen et al. 1969; "
        "Jacquemoud and Baret 1990), applied by the harness to the rendered fluxes "
        "(`harness.physics.plate.add_interfaces`); the scene's boxes are index-matched (transparent boundary)"),
    "dielectric_faces": (
        "after", "the leaf's two faces as smooth dielectric boundaries of index n(lambda) = n_P(800 nm) + "
        "index_shift + dispersion (n_P(lambda) - n_P(800 nm)), n_P the coefficient table's index (PROSPECT-D's, "
        "blended with PROSPECT-5's where coefficient_blend is on), with Fresnel "
        "reflection, refraction and total internal reflection; the loop solves the slab with these faces by "
        "adding-doubling (iadpython), and `python -m harness render-scene --geometry .` draws them as "
        "POV-Ray geometry (`povscenes/dielectric/ms_transport_dielectric.pov` of the harness) and renders "
        "every order inside them; the scene's box here is index-matched (transparent boundary)"),
    "bandpass": (
        "after", "the spectrometer's Gaussian slit function (fwhm_nm) and wavelength shift (offset_nm), an "
        "instrument effect applied to the rendered spectrum; the scene carries the 1 nm bands it averages"),
    "coefficient_blend": (
        "scene", "the specific absorption coefficients (and the faces' n(lambda)) blended between PROSPECT-D's "
        "and PROSPECT-5's calibrations with prospect5_weight (`harness.model.prospect_coefficients.blend`): "
        "already in each band's optical thicknesses in `bands.inc`"),
    "two_layer": (
        "scene", "two stacked media boxes (`leaf_two_layer.inc`), the upper with absorption_share and "
        "scattering_share of the leaf's optical thicknesses, the lower with the rest.  The plain render is the "
        "exact single scattering of the stack; the harness's model (and `render-scene`) renders each layer alone "
        "and combines them by flux adding with diffuse light between them (`harness.physics.plate.add_layers`)"),
}


def readme_text(leaf: ExportedLeaf) -> str:
    """Text of the folder's ``README.md``."""
    b = leaf.bands
    faces = "dielectric_faces" in leaf.effects  # rendered in full only as geometry
    in_scene = ["the leaf's slab media: absorption and scattering optical thickness per band "
                "(`bands.inc`), Henyey-Greenstein g = " + f"{b.g:g}" + ", index-matched boundary"]
    after = []
    for e in leaf.effects:
        where, text = _EFFECT_PLACES.get(e, ("after", "applied by the harness (harness.loop.effects)"))
        params = ", ".join(f"{k.split('.', 1)[1]} = {v:.6g}" for k, v in leaf.effect_params.items()
                           if k.startswith(e + "."))
        entry = f"`{e}`" + (f" ({params})" if params else "") + ": " + text
        (in_scene if where == "scene" else after).append(entry)
    bio = ", ".join(f"{k} = {v:.6g}" for k, v in leaf.biochemistry.as_dict().items())
    files = [
        ("leaf.pov", "the scene: the leaf tile, the reflectance and transmittance whites, the sun, a mesh_camera "
                     "of six detector rays; the band is the animation frame"),
        ("bands.inc", f"the numbers: {len(b)} bands x {b.layers} layer(s) of absorption and scattering optical "
                      "thickness, g, band wavelengths (nm), as `#declare` lines"),
        ("leaf_slab.inc", "one slab: a unit-thickness box of Henyey-Greenstein media, calibrated to reflectance "
                          "factors"),
    ]
    used, unused = "used by this leaf", "not used by this leaf"
    files += [("leaf_two_layer.inc", f"two stacked slabs, upper and lower ({used if b.layers == 2 else unused})"),
              ("sun.inc", f"the sun: a parallel light straight down ({unused if b.layers == 2 else used})"),
              ("distant_sun.inc", "the sun of a two-layer leaf: a point light 1000 units above (POV-Ray 3.7 "
                                  "does not attenuate a parallel light's shadow rays through a second media box; "
                                  f"{used if b.layers == 2 else unused})")]
    files += [
        ("white_reflector.inc, white_transmitter.inc", "the Lambertian whites (render to exactly 1.0)"),
        ("nadir_detector.inc", "one detector face of the mesh_camera, looking down or up"),
        ("leaf.ini", "POV-Ray settings: every band as one frame, 6 x 1 pixel OpenEXR images"),
        ("leaf.json", "the fitted leaf, machine-readable: biochemistry, effects and their parameters, "
                      "wavelengths, the bands' optical thicknesses"
                      + (", the loop's modelled spectrum" if leaf.model_r is not None else "")),
        ("README.md", "this file"),
    ]
    lines = [
        f"# Exported leaf {leaf.leaf_id}",
        "",
        (f"Source: {leaf.source}.  " if leaf.source else "")
        + (f"Made by: `{leaf.command}`." if leaf.command else ""),
        "",
        f"Biochemistry: {bio} (units: ug/cm2 for the pigments, cm for water, g/cm2 for dry matter; "
        "scattering is the optical thickness at 800 nm).  Effects: " + (", ".join(leaf.effects) or "none") + ".",
        "",
        f"Wavelengths of the spectrum: {leaf.wavelength_nm.size}, {leaf.wavelength_nm[0]:g}-"
        f"{leaf.wavelength_nm[-1]:g} nm; the scene holds {len(b)} bands"
        + (" (the 1 nm grid the bandpass averages around each wavelength)." if "bandpass" in leaf.effects
           else " (one per wavelength)."),
        "",
        "## Files",
        "",
        *[f"* `{name}`: {what}." for name, what in files],
        "",
        "## What is inside the scene, and what the harness adds",
        "",
        "Inside the scene:",
        "",
        *[f"* {x}." for x in in_scene],
        "",
        ("Not in this scene: computed by the harness (`python -m harness render-scene --geometry`, which renders "
         "the faces as POV-Ray geometry; the loop solves them exactly by adding-doubling, `harness.loop.effects`):"
         if faces else
         "Not in this scene: computed by the harness (`python -m harness render-scene`) from the rendered slabs, "
         "exactly as its closed loop does (`harness.loop.effects`):"),
        "",
        *([f"* {x}." for x in after] or ["* nothing."]),
        "",
        "## How to render",
        "",
        "* `povray leaf.ini` (POV-Ray 3.7, nothing else): one 6 x 1 OpenEXR image per band, `leaf<k>.exr`.  "
        "R = pixel 0 / pixel 2 and T = pixel 1 / pixel 5 (the whites render to 1.0): nadir reflectance and "
        "transmittance factors of the first order of scattering only, without the effects above.  One band: "
        "`povray leaf.ini +KFI<k> +KFF<k>`.",
        ("* `python -m harness render-scene --geometry .` (the harness): the slab inside its two dielectric "
         "faces, every order of scattering with POV-Ray (the faces refract and reflect each ray); writes "
         "`rt_geometry.csv` (wavelength_nm, R, T: hemispherical fractions of the incident flux, as the loop "
         "models them)" if faces else
         "* `python -m harness render-scene .` (the harness): every order of scattering with POV-Ray, and the "
         "effects applied after rendering; writes `rt.csv` (wavelength_nm, R, T: hemispherical fractions of "
         "the incident flux, as the loop models them)")
        + (", comparable with `leaf.json`'s `model`" if leaf.model_r is not None else "") + ".",
        "",
    ]
    return "\n".join(lines)
