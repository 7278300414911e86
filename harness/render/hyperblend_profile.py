"""HyperBlend's reference scene as a POV-Ray profile, and what each of its settings does to R and T.

HyperBlend (Riihiaho et al. 2022) images a 2 x 2 x 0.002 leaf with perspective
cameras (50 mm lens, 39.6 degree field of view) 2.5 units above and below it,
lights it with a sun of 11.4 degree angular size and Blender's default grey world
(radiance 0.050876 per unit sun strength from every side, below the leaf too),
and divides by a rough (Oren-Nayar, roughness 1) white that reads about 0.78 of
an ideal Lambertian.  The clean physical profile of this project (``leaf_batch.pov``)
has none of these: a nadir ray per face, a point sun at the zenith, no world
light, ideal whites.  ``povscenes/hyperblend/profile.pov`` renders one leaf or one
white per image under any mix of the settings (:class:`ProfileSettings`), so that
each can be switched on alone and its effect measured (:func:`setting_effects`).

What differs from Blender, by necessity:

* the world is a dome of 48 parallel lights (POV-Ray media are lit only by light
  sources, not by a background or radiosity), the sun a disc of 19;
* the Oren-Nayar white is a Lambertian of albedo 0.78 (same reading at normal
  incidence, not the same angular shape);
* media scatter once (the first order; :mod:`harness.render.multiple_scattering` adds
  the rest for the clean profile only);
* the camera image is 8 x 8 pixels, one ray each; R and T are image means over
  leaf and white, as HyperBlend's are.

R = mean(leaf seen from above) / mean(reflectance white seen from above);
T = mean(leaf seen from below) / mean(transmittance white seen from below).
Nothing here writes files except the render cache.
"""

from __future__ import annotations

import functools
import hashlib
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from harness.render import povray
from harness.render.backend import get_backend
from harness.render.cache import RenderCache, cache_key, default_cache_dir
from harness.model.params import LeafParams
from harness.model.result import ReflectanceTransmittance
from harness.scene.batch import SCENE_DIR, MediaQuality, number, scene_files_digest

__all__ = [
    "BLENDER_WORLD_RADIANCE",
    "HYPERBLEND",
    "IMAGE_PIXELS",
    "PHYSICAL",
    "PROFILE_DIR",
    "PROFILE_SCENE",
    "PROFILE_SLABS",
    "ProfileSettings",
    "SINGLE_SETTINGS",
    "SettingEffect",
    "effect_rows",
    "profile_include",
    "render_profile",
    "setting_effects",
]

PROFILE_DIR = SCENE_DIR / "hyperblend"
PROFILE_SCENE = "profile.pov"
#: Pixels per side of each profile image.
IMAGE_PIXELS = 8
#: Blender's default world colour (grey), radiance per unit sun strength and sr.
BLENDER_WORLD_RADIANCE = 0.050876


#: Leaf-like slabs (optical depths tau_a, tau_s and g) on which the settings are compared:
#: visible (chlorophyll-absorbing), green, red edge, near infrared, a thin and a
#: forward-scattering leaf, and two g values of HyperBlend's range.
PROFILE_SLABS = LeafParams(
    sigma_a=[4.0, 0.8, 0.3, 0.05, 0.05, 0.1, 0.3, 2.0],
    sigma_s=[1.5, 2.0, 2.5, 3.0, 0.5, 2.0, 2.0, 4.0],
    g=[0.3, 0.3, 0.3, 0.3, 0.0, 0.8, 0.0, 0.6],
)


@dataclass(frozen=True)
class ProfileSettings:
    """One mix of HyperBlend's scene settings.

    ``perspective``: 39.6 degree perspective cameras (else parallel nadir rays);
    ``sun_angle_deg``: angular diameter of the sun, degrees (0: a point);
    ``world_radiance``: uniform radiance of the world per unit sun irradiance, 1/sr;
    ``rough_white``: divide R by a white reading 0.78 of an ideal Lambertian.
    """

    perspective: bool = False
    sun_angle_deg: float = 0.0
    world_radiance: float = 0.0
    rough_white: bool = False

    def __post_init__(self):
        if not 0.0 <= float(self.sun_angle_deg) <= 30.0:
            raise ValueError(f"sun_angle_deg must be in [0, 30], got {self.sun_angle_deg}")
        if not 0.0 <= float(self.world_radiance) <= 1.0:
            raise ValueError(f"world_radiance must be in [0, 1] per unit sun irradiance, got {self.world_radiance}")


#: The clean physical profile (what ``leaf_batch.pov`` renders) and HyperBlend's.
PHYSICAL = ProfileSettings()
HYPERBLEND = ProfileSettings(perspective=True, sun_angle_deg=11.4, world_radiance=BLENDER_WORLD_RADIANCE,
                             rough_white=True)
#: Each of HyperBlend's settings alone, by name.
SINGLE_SETTINGS = {
    "perspective cameras (39.6 deg)": replace(PHYSICAL, perspective=True),
    "sun of 11.4 deg": replace(PHYSICAL, sun_angle_deg=11.4),
    "grey world light (0.050876)": replace(PHYSICAL, world_radiance=BLENDER_WORLD_RADIANCE),
    "rough white (0.78)": replace(PHYSICAL, rough_white=True),
}


def profile_include(target: int, side: int, settings: ProfileSettings, slab: tuple[float, float, float] = (0, 0, 0),
                    quality: MediaQuality = MediaQuality()) -> str:
    """Text of ``profile.inc``: #declare lines of validated numbers only."""
    tau_a, tau_s, g = slab
    values = {
        "Target": target, "CameraSide": side, "TauA": tau_a, "TauS": tau_s, "G": g,
        "Perspective": int(settings.perspective), "SunAngle": settings.sun_angle_deg,
        "WorldRadiance": settings.world_radiance, "UseRoughWhite": int(settings.rough_white),
        "MediaMethod": quality.method, "MediaIntervals": quality.intervals, "MediaSamples": quality.samples,
        "MediaAALevel": quality.aa_level,
    }
    lines = ["// profile.inc -- written by harness.render.hyperblend_profile from validated numbers; do not edit."]
    lines += [f"#declare {name} = {number(value)};" for name, value in values.items()]
    return "\n".join(lines) + "\n"


def _profile_files_digest() -> dict[str, str]:
    return {f"hyperblend/{p.name}": hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(PROFILE_DIR.glob("*")) if p.suffix in (".pov", ".inc")}


def _render_mean(include: str, scene_files: dict[str, str], cache: RenderCache, timeout_s: float) -> float:
    """Mean of the first channel of one profile image (cached); ``scene_files``: their digests."""
    key = cache_key({"scene": PROFILE_SCENE, "scene_files": scene_files, "profile_include": include,
                     "image": [IMAGE_PIXELS, IMAGE_PIXELS], "povray": povray.povray_version()})
    values = cache.get(key)
    if values is None:
        with tempfile.TemporaryDirectory(prefix="povleaf-profile-") as workdir:
            (Path(workdir) / "profile.inc").write_text(include)
            image = povray.render(povray.RenderJob(
                scene=PROFILE_DIR / PROFILE_SCENE, workdir=Path(workdir), width=IMAGE_PIXELS, height=IMAGE_PIXELS,
                library_paths=(PROFILE_DIR, SCENE_DIR), timeout_s=timeout_s))
        values = {"mean": np.array([float(image[..., 0].mean())])}
        cache.put(key, values)
    return float(values["mean"][0])


def render_profile(params: LeafParams, settings: ProfileSettings = HYPERBLEND, *,
                   quality: MediaQuality = MediaQuality(), cache: RenderCache | None = None,
                   workers: int | None = None, scheduler: str | None = None,
                   timeout_s: float = 600.0) -> ReflectanceTransmittance:
    """R and T of each slab in the profile ``settings``: two leaf images and the two
    whites (shared by all slabs), single scattering.  Unit-thickness slabs only
    (``params.thickness`` 1: the profile's lengths are in leaf thicknesses)."""
    if np.any(params.thickness != 1.0):
        raise ValueError("the profile scene draws unit-thickness slabs: give optical depths as coefficients")
    cache = cache if cache is not None else RenderCache(default_cache_dir())
    slabs = [(float(a), float(s), float(g)) for a, s, g in zip(params.sigma_a, params.sigma_s, params.g)]
    includes = [profile_include(1, 1, settings, quality=quality), profile_include(2, -1, settings, quality=quality)]
    includes += [profile_include(0, side, settings, slab, quality) for slab in slabs for side in (1, -1)]
    scene_files = {**scene_files_digest(SCENE_DIR), **_profile_files_digest()}  # once, not per image
    task = functools.partial(_render_mean, scene_files=scene_files, cache=cache, timeout_s=timeout_s)
    # a few dozen small images: in this process unless a scheduler is named
    with get_backend(scheduler, workers, tasks=len(includes), cluster=False) as backend:
        means = np.array(backend.map(task, includes, labels=[f"profile image {k}" for k in range(len(includes))]))
    white_r, white_t = means[0], means[1]
    leaf = means[2:].reshape(-1, 2)
    return ReflectanceTransmittance(leaf[:, 0] / white_r, leaf[:, 1] / white_t)


@dataclass(frozen=True)
class SettingEffect:
    """R and T of every slab under one settings mix, and their change from the physical profile."""

    label: str
    settings: ProfileSettings
    reflectance: np.ndarray
    transmittance: np.ndarray
    delta_r: np.ndarray
    delta_t: np.ndarray

    @property
    def relative_r(self) -> np.ndarray:
        return self.delta_r / np.where(self.reflectance - self.delta_r > 0, self.reflectance - self.delta_r, np.nan)

    @property
    def relative_t(self) -> np.ndarray:
        return self.delta_t / np.where(self.transmittance - self.delta_t > 0, self.transmittance - self.delta_t,
                                       np.nan)


def setting_effects(params: LeafParams, **render_kwargs) -> list[SettingEffect]:
    """The physical profile, each HyperBlend setting alone, and all of them (HyperBlend's profile)."""
    mixes = {"physical (clean)": PHYSICAL, **SINGLE_SETTINGS, "hyperblend (all four)": HYPERBLEND}
    base = render_profile(params, PHYSICAL, **render_kwargs)
    out = []
    for label, settings in mixes.items():
        got = base if settings == PHYSICAL else render_profile(params, settings, **render_kwargs)
        out.append(SettingEffect(label, settings, got.reflectance, got.transmittance,
                                 got.reflectance - base.reflectance, got.transmittance - base.transmittance))
    return out


def effect_rows(params: LeafParams, effects: list[SettingEffect]) -> tuple[list[str], list[list]]:
    """CSV rows: one per (settings mix, slab)."""
    header = ["profile", "tau_a", "tau_s", "g", "R", "T", "dR", "dT", "dR_relative", "dT_relative",
              *[f"setting_{k}" for k in asdict(PHYSICAL)]]
    rows = []
    for e in effects:
        for k in range(len(params)):
            rows.append([e.label, params.sigma_a[k], params.sigma_s[k], params.g[k], e.reflectance[k],
                         e.transmittance[k], e.delta_r[k], e.delta_t[k], e.relative_r[k], e.relative_t[k],
                         *asdict(e.settings).values()])
    return header, rows
