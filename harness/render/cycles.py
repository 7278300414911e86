"""Blender Cycles cross-renderer: the HyperBlend leaf rendered by a path tracer.

HyperBlend (R. A. Riihiaho, T. Rossi, I. Pölönen 2022, "HyperBlend: simulating
spectral reflectance and transmittance of leaf tissue with Blender", ISPRS
Annals V-3-2022) renders a leaf as a box of absorbing and scattering volume in
Blender Cycles (Blender Foundation, https://www.blender.org, Cycles path tracer,
https://www.cycles-renderer.org), lit by a sun and imaged from above and below,
each image divided by a white reference.  This module builds that scene in code,
through the ``bpy`` package (Blender as a Python module; pip ``bpy>=5.0,<5.1``,
wheels for CPython 3.11 only), so that the POV-Ray renders and the closed form
in :mod:`harness.physics.single_scattering` have an independent Monte Carlo renderer to
be checked against, including multiple scattering.

Scene (every setting is made in :func:`_configure_scene` and
:func:`_build_objects`, from Blender's factory settings, each with its reason):

* **Leaf.** A box of the slab's physical thickness ``d`` (z from -d to 0) and
  ``WIDTH_RATIO * d`` wide in x and y, with Volume Scatter (density
  ``sigma_s``, Henyey-Greenstein anisotropy ``g``, colour white) plus Volume
  Absorption (density ``sigma_a``, colour black: Cycles absorbs
  ``density * (1 - colour)``) and no surface shader, so the boundary is
  index matched and transparent.
* **Sun.** Straight down, strength 1 (irradiance 1 W/m^2 on a plane normal to
  it), angle 0 (collimated: a delta light, reached only by next-event
  estimation, so never seen by a camera ray; the unscattered beam is not
  counted, as in the closed form).
* **Cameras.** Orthographic, one above looking straight down and one below
  looking straight up, each framing a ``d`` x ``d`` patch at the centre of the
  leaf: every pixel is a nadir detector of radiance leaving along the normal.
* **Whites.** A Lambertian plate (Diffuse BSDF, white, roughness 0) seen from
  above and a Translucent BSDF plate (white) seen from below, in renders of
  their own (the leaf hidden), so they cannot interact with the leaf.  Both
  render to 1/pi exactly (tests/test_cycles.py).
* **World.** Black (background strength 0).

R is the mean leaf radiance seen from above over the Lambertian white's, T the
mean leaf radiance seen from below over the translucent white's: reflectance
and transmittance factors relative to an ideal Lambertian, as
:mod:`harness.physics.single_scattering` defines them.

Sampling: one sample per pixel
-------------------------------
Each pixel is rendered with exactly one Cycles sample, so the pixels of a leaf
image are independent, identically distributed Monte Carlo estimates; R and T
are their mean and the standard error is ``std / sqrt(pixels)``.  ``samples``
is therefore the number of pixels (paths) per R or T value (rounded up to a
square image).

Several samples per pixel are *not* used because with Cycles 5.0.1 they are
biased for these media.  ``benchmarks/cycles_timing.py --spp-bias`` (tau 2,
albedo 0.75, g 0, single scattering, 64 x 64 pixels, mean of 8 seeds) measured
R and T off the closed form by +1.5% and -1.6% at 4 spp, +0.2% and -0.5% at 64,
+0.04% and -0.09% at 256 (19 to 54 standard errors), and within 0.7 SE at
1 spp.  The bias shrinks roughly as 1/spp (about +0.012/spp in R, -0.012/spp
in T in an earlier 32 x 32 run: R = 0.092045 at 1024 spp against 0.092033),
does not depend on resolution or threads, and shows with every sampling pattern
tried (tabulated Sobol, Sobol-Burley, blue noise) and with ray-marched
("biased") volumes too; its cause inside Cycles was not identified.  At one
sample per pixel, 2**20 paths a value agreed with the closed form within 1.2 SE
on 8 values (relative SE down to 3e-5).  One more consequence, measured: at
1 spp every camera ray goes through its pixel's centre, so a ray on the image
diagonal met a face's diagonal edge exactly and missed both triangles; the
geometry is therefore shifted off the patch centre (see ``_place``).

Bounces: Cycles counts the scattering events *after* the first one.  With
``volume_bounces = 0`` a camera ray scatters once and takes the sun's light
there (next-event estimation), which is single scattering; the tests check it
against the closed form.  The default, 1024, is HyperBlend's order of magnitude
(it uses at least 512) and is multiple scattering.

Dielectric faces (:func:`render_cycles_faces`)
------------------------------------------------
The same box with a smooth Glass BSDF of index ``n`` on its surface: Cycles
refracts and reflects every ray at the faces (unpolarised Fresnel, total internal
reflection), so light reflected back inside re-enters the volume on its own path.
A delta sun cannot light a volume behind a refracting surface (Cycles' shadow rays
are not refracted), so the light is turned around by reciprocity instead: a
uniform sky of radiance 1 over one hemisphere (the world, black over the other,
reached only by paths that escape, ``sampling_method`` NONE) and the camera above
the leaf looking down.  For a laterally uniform slab in air, Helmholtz reciprocity
(``f(a -> b) = f(-b -> -a)``) makes the radiance leaving the top face along the
normal equal to the directional-hemispherical reflectance for a beam along the
normal when the sky is above, and to the transmittance of that beam when the sky is
below: ``L_up(nadir) / L_sky = R`` or ``T`` (normal beam -> hemisphere), the
quantities an integrating sphere measures and iadpython's ``Sample(n=...)``
computes (UR1, UT1: specular reflection and the unscattered beam included).  A
camera below the leaf under the upper sky would give the transmittance of the leaf
turned over, which differs for two unequal layers.  The sky itself is the reference
(every pixel reads 1 exactly, checked on every call).  At ``n = 1`` the box has no
surface shader and the same renders give the index-matched slab's hemispherical
R and T.

``bpy`` is one Blender per process, not thread safe: call :func:`render_cycles`
from one thread at a time.  Importing this module does not import ``bpy``;
:func:`bpy_available` says whether it can be.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.io.exr import read_exr_rgb
from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance

__all__ = [
    "CyclesError",
    "CyclesResult",
    "IDEAL_WHITE",
    "LAYER_GAP",
    "MIN_WIDTH_RATIO",
    "MULTIPLE_SCATTERING",
    "PATCH_RATIO",
    "SINGLE_SCATTERING",
    "WHITE_SIDE",
    "WIDTH_RATIO",
    "bpy_available",
    "render_cycles",
    "render_cycles_faces",
]

#: Lateral size of the leaf box over its thickness, as HyperBlend's 2 x 2 x 0.002.
#: Multiple scattering at albedo 0.99 with one seed (the same paths until one
#: reaches an edge; benchmarks/cycles_timing.py --leakage): against ratio 1000,
#: ratio 10 is 12.6 SE low in R at tau 0.1, g 0.5 (the longest free paths),
#: ratio 30 2.7 SE, ratio 100 0.03 SE and ratio 300 0.000; at tau 2 (g 0.5),
#: tau 10 (g 0.5) and tau 1 (g 0.9) ratio 30 already equals 1000 to 0.003 SE.
#: tests/test_cycles.py checks ratio 300 against 1000.
WIDTH_RATIO = 1000.0
#: Smallest lateral ratio accepted: below about 8 the faces' diagonals (see
#: _place) cross the imaged patch.
MIN_WIDTH_RATIO = 10.0
#: Side of the imaged patch over the thickness: the cameras see a PATCH_RATIO * d
#: square, 3/8 of the width from the nearest edge (see _place).
PATCH_RATIO = 1.0
#: Lateral offset of the leaf and plate centres from the imaged patch, over the
#: width (see _place): the patch is 3/8 of the width from the nearest edge.
_CENTRE_OFFSET = 0.125
#: Cycles volume bounce limit that gives single scattering (see module docstring).
SINGLE_SCATTERING = 0
#: Default volume (and total) bounce limit: multiple scattering, as HyperBlend.
MULTIPLE_SCATTERING = 1024
#: Side of the white-reference images, pixels (they are deterministic).
WHITE_SIDE = 64
#: Ideal radiance of a Lambertian white under unit irradiance, 1/pi.
IDEAL_WHITE = 1.0 / math.pi
#: Air between the two layers of :func:`render_cycles_faces`, over the leaf's thickness
#: (index matched: it only shifts light sideways; it keeps the boxes' faces apart).
LAYER_GAP = 1e-3


class CyclesError(RuntimeError):
    """bpy is missing, or a Cycles render did not produce a usable image."""


@dataclass(frozen=True)
class CyclesResult(ReflectanceTransmittance):
    """Cycles R and T factors with their Monte Carlo standard errors.

    Attributes
    ----------
    reflectance, transmittance : shape (N,); with ``detector`` "nadir", factors relative to
        an ideal Lambertian; with "hemispherical", fluxes for a beam along the normal.
    reflectance_se, transmittance_se : standard errors of the means, shape (N,).
    samples : independent paths (pixels, one sample each) behind every value.
    wall_s : wall time of the whole call, scene set-up and white renders included.
    seed : Cycles seed used for every render.
    volume_bounces : Cycles volume (and total) bounce limit; 0 is single scattering.
    white_reflector, white_transmitter : mean radiance of the two whites per unit
        irradiance (ideal: 1/pi), and their pixel standard deviations.
    blender_version : ``bpy.app.version_string``.
    detector : "nadir" (:func:`render_cycles`: against the whites) or "hemispherical"
        (:func:`render_cycles_faces`: against the sky; the whites NaN).
    index : refractive index of the faces (1: index matched, no surface).
    sky : radiance of the lit sky, the hemispherical reference (every pixel checked to read 1).
    """

    reflectance_se: np.ndarray = field(default=None)
    transmittance_se: np.ndarray = field(default=None)
    samples: int = 0
    wall_s: float = 0.0
    seed: int = 0
    volume_bounces: int = MULTIPLE_SCATTERING
    white_reflector: float = float("nan")
    white_transmitter: float = float("nan")
    white_reflector_std: float = float("nan")
    white_transmitter_std: float = float("nan")
    blender_version: str = ""
    detector: str = "nadir"
    index: float = 1.0
    sky: float = float("nan")

    def __post_init__(self):
        super().__post_init__()
        for name in ("reflectance_se", "transmittance_se"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != self.reflectance.shape:
                raise ValueError(
                    f"{name} shape {value.shape} differs from reflectance shape "
                    f"{self.reflectance.shape}"
                )
            object.__setattr__(self, name, value)


def bpy_available() -> tuple[bool, str]:
    """Whether ``bpy`` imports here, and if not, why (for skip messages)."""
    try:
        bpy = importlib.import_module("bpy")
    except Exception as err:  # ImportError, or a broken wheel failing on load
        return False, (
            f"bpy (Blender as a Python module) cannot be imported: {err!r}; "
            "install it with: pip install 'bpy>=5.0,<5.1' (CPython 3.11 only)"
        )
    return True, bpy.app.version_string


def render_cycles(
    params: LeafParams,
    *,
    samples: int,
    seed: int,
    volume_bounces: int = MULTIPLE_SCATTERING,
    width_ratio: float = WIDTH_RATIO,
    threads: int | None = None,
) -> CyclesResult:
    """Nadir R and T of every slab in ``params``, rendered by Blender Cycles.

    ``samples`` independent paths (pixels of one sample each) per value, rounded
    up to a square image (``result.samples`` says how many); ``seed`` is the
    Cycles seed; ``volume_bounces`` is Cycles' volume bounce limit (0: single
    scattering, :data:`SINGLE_SCATTERING`); ``width_ratio`` is the leaf's
    lateral size over its thickness; ``threads`` the Cycles CPU threads
    (default: every CPU).  One Blender scene serves every slab: each slab costs
    two renders (above, below) and the whites two more per call.
    """
    samples, seed, volume_bounces, threads = _checked(params, samples, seed, volume_bounces, width_ratio,
                                                      threads)
    import bpy

    start = time.perf_counter()
    side = math.isqrt(samples - 1) + 1  # smallest square image with >= samples pixels
    scene = _configure_scene(bpy, side=side, seed=seed, volume_bounces=volume_bounces,
                             threads=threads)
    objects = _build_objects(bpy, scene)
    reflectance = np.empty(len(params))
    transmittance = np.empty(len(params))
    reflectance_se = np.empty(len(params))
    transmittance_se = np.empty(len(params))
    with tempfile.TemporaryDirectory(prefix="povleaf-cycles-") as workdir:
        renderer = _Renderer(bpy, scene, Path(workdir))
        whites = {}
        # The whites are deterministic (every pixel the same number), so a small
        # image measures them exactly and keeps the fixed cost of a call down.
        _set_resolution(scene, min(side, WHITE_SIDE))
        for key, plate, camera in (("reflector", objects.reflector, objects.top),
                                   ("transmitter", objects.transmitter, objects.bottom)):
            _show_only(objects, plate)
            _place(objects, thickness=1.0, width_ratio=width_ratio)
            whites[key] = renderer.render(camera, f"white_{key}")
        _set_resolution(scene, side)
        white_r, white_t = (float(whites[k].mean()) for k in ("reflector", "transmitter"))
        for name, value in (("Lambertian", white_r), ("translucent", white_t)):
            if not value > 0.0:
                raise CyclesError(f"the {name} white rendered {value!r}, not a positive radiance")
        _show_only(objects, objects.leaf)
        for i in range(len(params)):
            _set_box(objects.leaf, params.sigma_a[i], params.sigma_s[i], params.g[i])
            _place(objects, thickness=float(params.thickness[i]), width_ratio=width_ratio)
            above = renderer.render(objects.top, f"leaf{i}_above")
            below = renderer.render(objects.bottom, f"leaf{i}_below")
            reflectance[i], reflectance_se[i] = _ratio_and_se(above, whites["reflector"])
            transmittance[i], transmittance_se[i] = _ratio_and_se(below, whites["transmitter"])
    return CyclesResult(
        reflectance=reflectance,
        transmittance=transmittance,
        reflectance_se=reflectance_se,
        transmittance_se=transmittance_se,
        samples=side * side,
        wall_s=time.perf_counter() - start,
        seed=seed,
        volume_bounces=volume_bounces,
        white_reflector=white_r,
        white_transmitter=white_t,
        white_reflector_std=float(whites["reflector"].std()),
        white_transmitter_std=float(whites["transmitter"].std()),
        blender_version=bpy.app.version_string,
    )


def render_cycles_faces(
    params: LeafParams,
    index: float,
    *,
    samples: int,
    seed: int,
    lower_layer: LeafParams | None = None,
    volume_bounces: int = MULTIPLE_SCATTERING,
    width_ratio: float = WIDTH_RATIO,
    threads: int | None = None,
) -> CyclesResult:
    """Hemispherical R and T of slabs with smooth dielectric faces, for a beam along the
    normal, rendered by Blender Cycles (module docstring, "Dielectric faces").

    Parameters
    ----------
    params : LeafParams
        The slabs (coefficients per unit length, g, thickness); with ``lower_layer``, the
        upper layer of each leaf.
    index : float
        Refractive index of both faces against air, 1-3 (unitless); 1: no surface.
    lower_layer : LeafParams, optional
        A second layer under each slab (its own coefficients, g and thickness): a second
        box, :data:`LAYER_GAP` below the first, the faces between them open (a Transparent
        BSDF where the outer faces are glass, no surface at n = 1), so light crosses from one
        layer to the other with no index step and its angular distribution intact.  The gap is air, index matched: it only shifts light
        sideways, which a laterally uniform slab does not see; it keeps Cycles from
        meeting two coincident faces (where it may skip one).
    samples, seed, width_ratio, threads
        As :func:`render_cycles`.
    volume_bounces : int
        Cycles' volume bounce limit.  No light is sampled directly here, so it admits
        ``volume_bounces`` orders of scattering (0: none; not one as in :func:`render_cycles`);
        the default, 1024, is all of them.  Reflections and refractions at the faces have
        caps of their own, and every bounce counts against Cycles' total cap; all three are
        1024, Cycles' largest (a path that reaches it carries albedo^1024 at most from its
        volume bounces).

    Returns
    -------
    CyclesResult
        ``detector`` "hemispherical": all light leaving the lit face (the specular
        reflection included) and the far face (the unscattered beam included), as
        fractions of the incident flux, with their standard errors; ``sky`` the
        reference radiance.

    References
    ----------
    H. von Helmholtz (1856), Handbuch der physiologischen Optik (reciprocity);
    F. E. Nicodemus et al. (1977), Geometrical considerations and nomenclature for
    reflectance, NBS Monograph 160 (directional-hemispherical reflectance);
    S. A. Prahl (1995), The adding-doubling method, for the exact values compared with
    (iadpython, :func:`harness.physics.dielectric_slab.dielectric_slab`).
    """
    if isinstance(index, bool) or not isinstance(index, (int, float)) or not 1.0 <= index <= 3.0:
        raise ValueError(f"index must be a number in [1, 3], got {index!r}")
    if lower_layer is not None and (not isinstance(lower_layer, LeafParams) or len(lower_layer) != len(params)):
        raise ValueError(f"lower_layer must be LeafParams of {len(params)} slabs, like params")
    samples, seed, volume_bounces, threads = _checked(params, samples, seed, volume_bounces, width_ratio,
                                                      threads)
    import bpy

    start = time.perf_counter()
    side = math.isqrt(samples - 1) + 1
    scene = _configure_scene(bpy, side=side, seed=seed, volume_bounces=volume_bounces, threads=threads)
    objects = _build_objects(bpy, scene)
    sky_side = _light_by_sky(bpy, scene, objects)
    if index > 1.0:
        _add_faces(bpy, scene, objects, float(index))
    boxes = [objects.leaf] if lower_layer is None else _stacked_boxes(bpy, scene, objects.leaf)
    layers = [params] if lower_layer is None else [params, lower_layer]
    values = np.empty((4, len(params)))
    with tempfile.TemporaryDirectory(prefix="povleaf-cycles-") as workdir:
        renderer = _Renderer(bpy, scene, Path(workdir))
        # R: the camera above under the sky above; T: the same camera under the sky below
        for row, sky_above in ((0, True), (2, False)):
            sky_side.operation = "GREATER_THAN" if sky_above else "LESS_THAN"
            _show_only(objects, None)
            for box in boxes:
                box.hide_render = True
            _place(objects, thickness=1.0, width_ratio=width_ratio)
            _set_resolution(scene, min(side, WHITE_SIDE))  # the sky is deterministic, as the whites
            lit, unlit = (objects.bottom, objects.top) if sky_above else (objects.top, objects.bottom)
            sky = renderer.render(lit, "sky_lit")
            dark = renderer.render(unlit, "sky_unlit")
            if not (sky.min() == 1.0 and sky.max() == 1.0 and not dark.any()):
                raise CyclesError(f"the sky did not render as a uniform hemisphere of radiance 1: lit "
                                  f"{sky.min()!r}-{sky.max()!r}, unlit up to {dark.max()!r}")
            _set_resolution(scene, side)
            for box in boxes:
                box.hide_render = False
            for i in range(len(params)):
                for box, layer in zip(boxes, layers):
                    _set_box(box, layer.sigma_a[i], layer.sigma_s[i], layer.g[i])
                _place_stack(objects, boxes, [float(layer.thickness[i]) for layer in layers], width_ratio)
                seen = renderer.render(objects.top, f"leaf{i}_{row}")
                values[row:row + 2, i] = _ratio_and_se(seen, sky)
    nan = float("nan")
    return CyclesResult(
        reflectance=values[0], transmittance=values[2], reflectance_se=values[1], transmittance_se=values[3],
        samples=side * side, wall_s=time.perf_counter() - start, seed=seed, volume_bounces=volume_bounces,
        white_reflector=nan, white_transmitter=nan, blender_version=bpy.app.version_string,
        detector="hemispherical", index=float(index), sky=1.0,
    )


def _checked(params, samples, seed, volume_bounces, width_ratio, threads) -> tuple[int, int, int, int]:
    """The render arguments checked (ValueError, TypeError; CyclesError without bpy)."""
    if not isinstance(params, LeafParams):
        raise TypeError(f"params must be LeafParams, got {type(params).__name__}")
    samples = _positive_int("samples", samples)
    if samples < 2:
        raise ValueError(f"samples must be >= 2 for a standard error, got {samples}")
    seed = _nonnegative_int("seed", seed)
    volume_bounces = _nonnegative_int("volume_bounces", volume_bounces)
    if not (isinstance(width_ratio, (int, float)) and not isinstance(width_ratio, bool)
            and math.isfinite(width_ratio) and width_ratio >= MIN_WIDTH_RATIO):
        raise ValueError(
            f"width_ratio must be a finite number >= {MIN_WIDTH_RATIO}, got {width_ratio!r}"
        )
    threads = (os.cpu_count() or 1) if threads is None else _positive_int("threads", threads)
    ok, why = bpy_available()
    if not ok:
        raise CyclesError(why)
    return samples, seed, volume_bounces, threads


def _ratio_and_se(leaf: np.ndarray, white: np.ndarray) -> tuple[float, float]:
    """Mean leaf pixel over mean white pixel, and its standard error.

    Pixels are independent one-sample estimates, so each mean has the error
    std / sqrt(n); the two add in quadrature in the ratio.  The whites are
    deterministic (every pixel the same number, tested), so in practice only
    the leaf's spread enters.
    """
    leaf = leaf.reshape(-1)
    white = white.reshape(-1)
    leaf_mean, white_mean = float(leaf.mean()), float(white.mean())
    leaf_se = float(leaf.std(ddof=1)) / math.sqrt(leaf.size)
    white_se = float(white.std(ddof=1)) / math.sqrt(white.size)
    ratio = leaf_mean / white_mean
    return ratio, math.hypot(leaf_se / white_mean, ratio * white_se / white_mean)


# --------------------------------------------------------------------------- scene


def _configure_scene(bpy, *, side: int, seed: int, volume_bounces: int, threads: int):
    """Factory settings, then every render setting that matters, each with its reason."""
    # Start from Blender's factory state with no objects: nothing from a user's
    # startup file or preferences can reach the scene.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"  # reproducible everywhere; no GPU assumed
    render = scene.render
    render.threads_mode = "FIXED"
    render.threads = threads  # as asked, not Blender's guess

    # --- sampling: plain, unbiased Monte Carlo with a fixed seed
    cycles.samples = 1  # one sample per pixel: see "Sampling" in the module docstring
    # Denoiser and adaptive sampling (both on in factory settings) bias the mean:
    # with them a white under this sun read 13% above 1/pi on a 4x4 image.
    cycles.use_denoising = False
    cycles.use_preview_denoising = False
    cycles.use_adaptive_sampling = False  # a noise-driven sample count biases the mean
    cycles.time_limit = 0.0  # no time-based stop: the sample count is exact
    cycles.use_sample_subset = False
    cycles.seed = seed  # fixed seed: renders repeat bit for bit
    cycles.use_animated_seed = False
    # Tabulated Sobol decorrelates pixels by hashing; AUTOMATIC may pick blue
    # noise, which correlates neighbouring pixels and would break SE = std/sqrt(n).
    cycles.sampling_pattern = "TABULATED_SOBOL"
    cycles.scrambling_distance = 1.0  # < 1 correlates pixels (a speed-up trick)
    cycles.auto_scrambling_distance = False
    cycles.preview_scrambling_distance = False
    cycles.use_guiding = False  # path guiding learns across samples: keep paths independent
    cycles.sample_clamp_direct = 0.0  # clamping biases bright samples: off
    cycles.sample_clamp_indirect = 0.0  # (factory default clamps indirect light at 10)
    cycles.light_sampling_threshold = 0.0  # no light-contribution roulette
    cycles.use_light_tree = False  # one light: sample it always
    # The sun is a delta light: only next-event estimation can reach it.
    cycles.direct_light_sampling_type = "NEXT_EVENT_ESTIMATION"

    # --- bounces
    cycles.max_bounces = volume_bounces  # total cap; only volume scattering bounces here
    cycles.volume_bounces = volume_bounces  # 0: single scattering (module docstring)
    # The only surfaces are the whites, each rendered alone: light leaving them
    # goes to the black world, so surface bounces beyond the first hit add
    # nothing (0 saves tracing them); the white renders are deterministic.
    cycles.diffuse_bounces = 0
    cycles.glossy_bounces = 0
    cycles.transmission_bounces = 0
    # Each crossing of the leaf's shader-less boundary is a transparent bounce:
    # never let the cap cut a path.
    cycles.transparent_max_bounces = 1024
    cycles.min_transparent_bounces = 1024  # no Russian roulette on boundary crossings
    cycles.min_light_bounces = 0  # Russian roulette allowed from the start (unbiased)
    cycles.caustics_reflective = True  # no caustic paths filtered out (none exist: no glossy)
    cycles.caustics_refractive = True
    cycles.blur_glossy = 0.0  # "filter glossy" off: it blurs (biases) glossy paths
    cycles.use_fast_gi = False  # no AO approximation of indirect light

    # --- volumes: homogeneous (constant densities), integrated without steps
    # Null scattering (the default, "unbiased"); ray-marching would add step
    # controls that only matter for heterogeneous media.
    cycles.volume_biased = False
    cycles.volume_step_rate = 1.0
    cycles.volume_max_steps = 1024

    # --- film and colour: linear radiance, nothing added
    cycles.film_exposure = 1.0  # a multiplier: 1 is "exposure 0"
    render.film_transparent = False
    cycles.pixel_filter_type = "BOX"  # each sample inside its own pixel, equal weight
    cycles.filter_width = 1.0
    render.use_motion_blur = False
    render.use_persistent_data = False  # every render syncs the scene as it stands
    render.use_compositing = False  # the render result straight to the file
    render.use_sequencer = False
    render.dither_intensity = 0.0  # dither is for 8-bit output; off for certainty
    scene.view_settings.view_transform = "Standard"  # no AgX/Filmic tone curve
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    # OpenEXR, 32-bit float, uncompressed: Blender writes scene-linear floats
    # (no view transform on float files), read back exactly.
    image = render.image_settings
    image.file_format = "OPEN_EXR"
    image.color_mode = "RGB"
    image.color_depth = "32"
    image.exr_codec = "NONE"
    _set_resolution(scene, side)
    render.resolution_percentage = 100
    render.pixel_aspect_x = 1.0
    render.pixel_aspect_y = 1.0
    render.use_border = False

    # --- black world: the only light is the sun
    world = bpy.data.worlds.new("black")
    scene.world = world
    if world.node_tree is None:  # Blender < 5 needs it switched on; 5.x deprecates the switch
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    return scene


@dataclass
class _Objects:
    leaf: object
    reflector: object
    transmitter: object
    top: object
    bottom: object


def _build_objects(bpy, scene) -> _Objects:
    """Leaf box, the two whites, the sun and the two cameras."""
    import bmesh

    def link(obj):
        scene.collection.objects.link(obj)
        return obj

    # Sun straight down (a sun lamp points along its local -z), irradiance 1.
    sun = bpy.data.lights.new("sun", "SUN")
    sun.energy = 1.0  # W/m^2 on a plane normal to the beam
    sun.angle = 0.0  # collimated: a delta distant light
    sun.color = (1.0, 1.0, 1.0)
    sun.use_shadow = True  # the beam is attenuated through the leaf
    sun.cycles.max_bounces = 1024
    sun.cycles.use_multiple_importance_sampling = False  # delta light: NEE only
    sun.cycles.is_caustics_light = False
    sun_obj = link(bpy.data.objects.new("sun", sun))
    sun_obj.rotation_euler = (0.0, 0.0, 0.0)
    sun_obj.visible_camera = False  # invisible to camera rays (it cannot be hit anyway)

    # Leaf: unit cube, scaled per slab in _place; volume shader only.
    mesh = bpy.data.meshes.new("leaf")
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)  # centred, side 1, outward normals
    bm.to_mesh(mesh)
    bm.free()
    leaf = link(bpy.data.objects.new("leaf", mesh))
    material = bpy.data.materials.new("leaf")
    _use_nodes(material)
    tree = material.node_tree
    tree.nodes.clear()
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.target = "CYCLES"
    scatter = tree.nodes.new("ShaderNodeVolumeScatter")
    scatter.phase = "HENYEY_GREENSTEIN"
    scatter.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)  # sigma_s = density
    absorption = tree.nodes.new("ShaderNodeVolumeAbsorption")
    absorption.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)  # sigma_a = density
    add = tree.nodes.new("ShaderNodeAddShader")
    tree.links.new(scatter.outputs["Volume"], add.inputs[0])
    tree.links.new(absorption.outputs["Volume"], add.inputs[1])
    tree.links.new(add.outputs["Shader"], output.inputs["Volume"])
    # Nothing linked to output.inputs["Surface"]: an index-matched, invisible boundary.
    material.cycles.volume_sampling = "DISTANCE"  # equiangular is for lights in the volume
    material.cycles.volume_interpolation = "LINEAR"  # no textures: irrelevant, set for completeness
    leaf.data.materials.append(material)

    def plate(name, shader, **inputs):
        plane = bpy.data.meshes.new(name)
        bm = bmesh.new()
        bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=0.5)  # side 1, normal +z
        bm.to_mesh(plane)
        bm.free()
        obj = link(bpy.data.objects.new(name, plane))
        mat = bpy.data.materials.new(name)
        _use_nodes(mat)
        nodes = mat.node_tree.nodes
        nodes.clear()
        out = nodes.new("ShaderNodeOutputMaterial")
        out.target = "CYCLES"
        bsdf = nodes.new(shader)
        for key, value in inputs.items():
            bsdf.inputs[key].default_value = value
        mat.node_tree.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
        obj.data.materials.append(mat)
        return obj

    # Lambertian white: Diffuse BSDF with roughness 0 (not Oren-Nayar).
    reflector = plate("white_reflector", "ShaderNodeBsdfDiffuse",
                      Color=(1.0, 1.0, 1.0, 1.0), Roughness=0.0)
    # Lambertian transmitter: Translucent BSDF, all light out of the far side, cos-weighted.
    transmitter = plate("white_transmitter", "ShaderNodeBsdfTranslucent",
                        Color=(1.0, 1.0, 1.0, 1.0))

    def camera(name, looking_up: bool):
        cam = bpy.data.cameras.new(name)
        cam.type = "ORTHO"  # parallel rays: every pixel looks along the normal
        cam.sensor_fit = "AUTO"
        cam.shift_x = cam.shift_y = 0.0
        cam.dof.use_dof = False
        obj = link(bpy.data.objects.new(name, cam))
        # A camera looks along its local -z: identity looks down, x-rotation pi looks up.
        obj.rotation_euler = (math.pi if looking_up else 0.0, 0.0, 0.0)
        return obj

    return _Objects(leaf=leaf, reflector=reflector, transmitter=transmitter,
                    top=camera("above", False), bottom=camera("below", True))


def _light_by_sky(bpy, scene, objects: _Objects):
    """Replace the sun by a sky of radiance 1 over one hemisphere, black over the other; the
    Math node whose operation picks the hemisphere (GREATER_THAN: the upper, LESS_THAN: the lower).

    The world's ``Generated`` coordinate is the ray's direction, so the sign of its z tells
    the halves apart.  The world is not light-sampled (``sampling_method`` NONE): paths that
    escape count it with full weight, the unbiased estimate when shadow rays cannot
    pass the faces anyway.
    """
    bpy.data.objects["sun"].hide_render = True
    world = scene.world
    nodes, links = world.node_tree.nodes, world.node_tree.links
    background = nodes["Background"]
    background.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    above = _z_test(world.node_tree, "Generated", "GREATER_THAN", 0.0)
    links.new(above.outputs["Value"], background.inputs["Strength"])  # 1 on the lit side, 0 on the other
    world.cycles.sampling_method = "NONE"
    return above


def _z_test(tree, coordinate: str, operation: str, threshold: float):
    """A Math node of ``tree``: 1 where the z of the ``coordinate`` output of a Texture Coordinate
    node passes ``operation`` against ``threshold`` (GREATER_THAN, LESS_THAN), else 0."""
    coordinates = tree.nodes.new("ShaderNodeTexCoord")
    split = tree.nodes.new("ShaderNodeSeparateXYZ")
    test = tree.nodes.new("ShaderNodeMath")
    test.operation = operation
    test.inputs[1].default_value = threshold
    tree.links.new(coordinates.outputs[coordinate], split.inputs[0])
    tree.links.new(split.outputs["Z"], test.inputs[0])
    return test


def _add_faces(bpy, scene, objects: _Objects, index: float) -> None:
    """A smooth Glass BSDF of ``index`` on the leaf box's surface, with bounce caps for it."""
    tree = objects.leaf.data.materials[0].node_tree
    output = next(node for node in tree.nodes if node.bl_idname == "ShaderNodeOutputMaterial")
    glass = tree.nodes.new("ShaderNodeBsdfGlass")
    glass.distribution = "GGX"  # roughness 0: a perfectly smooth (singular) interface
    glass.inputs["Roughness"].default_value = 0.0
    glass.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)  # no absorption at the face
    glass.inputs["IOR"].default_value = index
    tree.links.new(glass.outputs["BSDF"], output.inputs["Surface"])
    cycles = scene.cycles
    # Refractions and internal reflections are transmission and glossy bounces: cap them at
    # Cycles' largest bounce count, as the volume's (a path that reaches it carries albedo^1024)
    cycles.max_bounces = 1024
    cycles.glossy_bounces = 1024
    cycles.transmission_bounces = 1024


def _set_resolution(scene, side: int) -> None:
    scene.render.resolution_x = side
    scene.render.resolution_y = side


def _use_nodes(datablock) -> None:
    """Make sure a material has its node tree (always there from Blender 5.0 on)."""
    if datablock.node_tree is None:
        datablock.use_nodes = True


def _stacked_boxes(bpy, scene, upper) -> list:
    """The leaf box and a copy under it, [upper, lower], each with a material of its own (one
    medium per box) whose surface is open on the face they turn to each other.

    One material per box: Cycles keeps a volume stack by object and shader, and a box whose
    faces carried two materials did not leave its medium behind when a ray left through the
    other one (measured: a slab over an empty box reflected 0.31 instead of 0.255).  The inner
    face is told apart in the shader instead: its object z is -1/2 (upper) or +1/2 (lower),
    and there a Transparent BSDF (the light passes straight on) replaces the glass.
    """
    lower = upper.copy()
    lower.data = upper.data.copy()
    lower.name = "leaf_lower"
    scene.collection.objects.link(lower)
    template = upper.data.materials[0]
    for box, inner_side in ((upper, -1.0), (lower, 1.0)):
        material = template.copy()
        box.data.materials.clear()
        box.data.materials.append(material)
        tree = material.node_tree
        output = next(node for node in tree.nodes if node.bl_idname == "ShaderNodeOutputMaterial")
        faces = [link.from_socket for link in output.inputs["Surface"].links]
        if not faces:
            continue  # index matched: no surface anywhere
        # the inner face at object z = -1/2 (upper) or +1/2 (lower); the others at z >= 0 or <= 0
        inner = (_z_test(tree, "Object", "LESS_THAN", -0.49) if inner_side < 0
                 else _z_test(tree, "Object", "GREATER_THAN", 0.49))
        passing = tree.nodes.new("ShaderNodeBsdfTransparent")
        passing.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        mix = tree.nodes.new("ShaderNodeMixShader")
        tree.links.new(inner.outputs["Value"], mix.inputs["Fac"])
        tree.links.new(faces[0], mix.inputs[1])  # Fac 0: the glass
        tree.links.new(passing.outputs["BSDF"], mix.inputs[2])  # Fac 1: open
        tree.links.new(mix.outputs["Shader"], output.inputs["Surface"])
    return [upper, lower]


def _set_box(box, sigma_a: float, sigma_s: float, g: float) -> None:
    """The volume of every material of ``box`` (one medium per box)."""
    for material in box.data.materials:
        for node in material.node_tree.nodes:
            if node.bl_idname == "ShaderNodeVolumeScatter":
                node.inputs["Density"].default_value = float(sigma_s)
                node.inputs["Anisotropy"].default_value = float(g)
            elif node.bl_idname == "ShaderNodeVolumeAbsorption":
                node.inputs["Density"].default_value = float(sigma_a)


def _place_stack(objects: _Objects, boxes: list, thicknesses: list[float], width_ratio: float) -> None:
    """Frame the boxes stacked from z = 0 down (LAYER_GAP of the total between them)."""
    _place(objects, thickness=sum(thicknesses) * (1 + LAYER_GAP * (len(boxes) - 1)), width_ratio=width_ratio)
    total = sum(thicknesses)
    width = width_ratio * total
    top = 0.0
    for box, thickness in zip(boxes, thicknesses):
        box.scale = (width, width, thickness)
        box.location = (_CENTRE_OFFSET * width, 0.0, top - thickness / 2)
        top -= thickness + LAYER_GAP * total


def _place(objects: _Objects, *, thickness: float, width_ratio: float) -> None:
    """Size the leaf and whites to ``thickness`` and frame the central patch."""
    width = width_ratio * thickness
    # Every face is two triangles split along a diagonal through its centre, and
    # a camera ray exactly on that shared edge can miss both (measured: the
    # pixels on the image diagonal read 0).  So the leaf and the plates are
    # centred OFFSET * width off the patch in x, which puts the diagonals at
    # least OFFSET * width / sqrt(2) from the imaged patch and the nearest edge
    # (1/2 - OFFSET) * width away.
    shift = _CENTRE_OFFSET * width
    objects.leaf.scale = (width, width, thickness)
    objects.leaf.location = (shift, 0.0, -thickness / 2)  # top face at z = 0
    for plate in (objects.reflector, objects.transmitter):
        plate.scale = (width, width, 1.0)
        plate.location = (shift, 0.0, 0.0)
    patch = PATCH_RATIO * thickness
    for cam, z in ((objects.top, 2.0 * thickness), (objects.bottom, -3.0 * thickness)):
        cam.location = (0.0, 0.0, z)
        cam.data.ortho_scale = patch
        cam.data.clip_start = 0.5 * thickness  # the leaf lies 1d to 2d away
        cam.data.clip_end = 10.0 * thickness


def _show_only(objects: _Objects, shown) -> None:
    for obj in (objects.leaf, objects.reflector, objects.transmitter):
        obj.hide_render = obj is not shown


class _Renderer:
    """Render one camera to a 32-bit EXR and read its pixels back."""

    def __init__(self, bpy, scene, workdir: Path):
        self.bpy = bpy
        self.scene = scene
        self.workdir = workdir
        self.log = workdir / "cycles.log"

    def render(self, camera, name: str) -> np.ndarray:
        path = self.workdir / f"{name}.exr"
        self.scene.camera = camera
        self.scene.render.filepath = str(path)
        with _stdout_to(self.log):
            self.bpy.ops.render.render(write_still=True)
        if not path.is_file():
            raise CyclesError(f"Cycles wrote no image for {name}; log:\n{_tail(self.log)}")
        pixels = _read_float_exr(path, self.scene.render.resolution_x)
        path.unlink()
        return pixels


def _read_float_exr(path: Path, side: int) -> np.ndarray:
    """One radiance value per pixel from a grey 32-bit float RGB EXR, float64 (side, side)."""
    try:
        rgb = read_exr_rgb(path, pixel_type=np.float32)
    except ValueError as error:
        raise CyclesError(str(error)) from error
    if rgb.shape != (side, side, 3):
        raise CyclesError(f"{path.name} has shape {rgb.shape}, expected {(side, side, 3)}")
    if not np.isfinite(rgb).all():
        raise CyclesError(f"{path.name} has non-finite pixels")
    # Grey media, grey lights: the three channels must be the same numbers.
    if not (np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2])):
        raise CyclesError(f"{path.name}: R, G and B differ in a grey scene")
    return rgb[..., 1]


@contextlib.contextmanager
def _stdout_to(log: Path):
    """Send Blender's C-level stdout (progress lines) to ``log`` for the duration."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    with open(log, "ab") as sink:
        os.dup2(sink.fileno(), 1)
        try:
            yield
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)


def _tail(log: Path, chars: int = 2000) -> str:
    try:
        return log.read_text(errors="replace")[-chars:]
    except OSError:
        return "(no log)"


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _nonnegative_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)
