"""The radiometric calibration of the scenes, checked by rendering with POV-Ray 3.7.

* The white references render to their ideal values (irradiance 1 -> pixel 1.0
  exactly) and are ideal Lambertian: the same radiance from every view angle,
  and nothing from the wrong side.
* The calibration claim of povscenes/leaf_slab.inc: a raw POV-Ray media slab
  (scattering colour sigma_s, default extinction) gives a leaf/white ratio 4x
  the closed-form reflectance and transmittance factors; the project's slab
  (sigma_s / 4 with `extinction 4`) gives 1x.

Error budget: pixels are half floats, relative rounding at most 2**-11
(4.88e-4) for values >= 2**-14; a value computed within a few float32 ulps of
1.0 rounds to exactly 1.0 (the halves next to 1 are 4.9e-4 below and 9.8e-4
above).  The media discretisation error at tau <= 0.05 is below 1.3e-5 relative,
at tau = 5 it is 4.7e-5 on R and 1e-5 on T (measured, see
tests/test_single_scattering_render.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.render import povray
from harness.render.cache import RenderCache
from harness.render.forward import calibrate, forward, render_batch_image
from harness.model.params import LeafParams
from harness.scene.batch import SCENE_DIR, MediaQuality, batch_include, pack_tiles
from harness.physics.single_scattering import slab_single_scattering

pytestmark = pytest.mark.requires_povray

HALF_REL = 2.0**-11


def _render(workdir: Path, scene_text: str, width: int) -> np.ndarray:
    """Render a scene written into workdir, with the project's scene files on +L."""
    scene = workdir / "scene.pov"
    scene.write_text(scene_text)
    image = povray.render(
        povray.RenderJob(scene=scene, workdir=workdir, width=width, height=1, library_paths=(SCENE_DIR,))
    )
    return image[0]


# --------------------------------------------------------------------------
# 3. White references.
# --------------------------------------------------------------------------


def test_white_references_render_irradiance_in_the_batch_scene(tmp_path):
    """The project's batch scene, raw image: both whites are exactly 1.0.

    Sun irradiance 1 at normal incidence, `diffuse 1` returns irradiance * cos
    = 1; a float32 result within a few ulps of 1 is exactly 1.0 as a half.
    """
    params = LeafParams([0.2, 1.0, 0.0], [0.5, 0.0, 3.0], [0.0, 0.0, 0.9])
    tiles = pack_tiles(params)
    image = render_batch_image(tiles, batch_include(tiles, MediaQuality()), tmp_path)
    row = image[0]
    n = tiles.tile_count
    ones, zeros = np.ones(3), np.zeros(3)
    assert np.array_equal(row[2 * n], ones), "reflectance white seen from above"
    assert np.array_equal(row[2 * n + 1], zeros), "reflectance white seen from below"
    assert np.array_equal(row[2 * (n + 1)], zeros), "transmittance white seen from above"
    assert np.array_equal(row[2 * (n + 1) + 1], ones), "transmittance white seen from below"
    values = calibrate(image, n)
    assert np.array_equal(values["white_reflector"], ones)
    assert np.array_equal(values["white_transmitter"], ones)


# A detector face whose ray hits Target from zenith angle Theta (degrees, from
# the plate normal) and azimuth Phi, from above (Down = true) or below, starting
# Distance away.  The face is nadir_detector.inc's level face (vertex order
# found by rendering) rotated as a whole: rotation keeps the winding, so its
# ray direction rotates with it.
VIEW_FACE_MACRO = """
#macro ViewFace(Target, Theta, Phi, Down, Distance)
  #local S = DetectorFaceSize;
  #if (Down)
    #local V0 = <-S, 0, -S>; #local V1 = <0, 0, S>; #local V2 = <S, 0, -S>; #local D = -y;
  #else
    #local V0 = <-S, 0, -S>; #local V1 = <S, 0, -S>; #local V2 = <0, 0, S>; #local D = y;
  #end
  #local C = Target - Distance * vrotate(vrotate(D, <0, 0, Theta>), <0, Phi, 0>);
  triangle {
    C + vrotate(vrotate(V0, <0, 0, Theta>), <0, Phi, 0>),
    C + vrotate(vrotate(V1, <0, 0, Theta>), <0, Phi, 0>),
    C + vrotate(vrotate(V2, <0, 0, Theta>), <0, Phi, 0>)
  }
#end
"""

#: (zenith, azimuth) view angles in degrees.
VIEWS = [(0, 0), (30, 0), (60, 0), (30, 90), (60, 225), (75, 300)]


def test_white_references_are_lambertian(tmp_path):
    """Both plates: the same radiance at every view angle; nothing from the wrong side.

    A control plate with a pure Phong finish (phong 1, phong_size 1: radiance
    cos of the angle between view and mirror direction, i.e. cos(zenith) under
    the vertical sun) proves the detector rays really arrive at the intended
    angles and hit the plates (a ray that misses sees background 0).  A view
    ray from Distance 0.5 at 60 degrees that were mirrored would land 0.87 from
    the plate centre, outside the plates' radius of 0.4.
    """
    faces = []
    labels = []
    for name, target in (("R", "RefAt + <0, 1, 0>"), ("T", "TraAt"), ("C", "CtlAt + <0, 1, 0>")):
        for down in (True, False):
            for theta, phi in VIEWS:
                faces.append(f"ViewFace({target}, {theta}, {phi}, {str(down).lower()}, 0.5)")
                labels.append((name, down, theta))
    scene = f"""#version 3.7;
#include "sun.inc"
#include "white_reflector.inc"
#include "white_transmitter.inc"
#include "nadir_detector.inc"
global_settings {{ assumed_gamma 1.0 ambient_light 0 max_trace_level 8 }}
background {{ rgb 0 }}
#declare RefAt = <0, 0, 0>;
#declare TraAt = <2, 0, 0>;
#declare CtlAt = <4, 0, 0>;
object {{ WhiteReflector translate RefAt }}
object {{ WhiteTransmitter translate TraAt }}
disc {{ <0, 1, 0>, y, LeafWidth / 2 pigment {{ rgb 1 }}
  finish {{ ambient 0 emission 0 diffuse 0 specular 0 phong 1 phong_size 1 }} translate CtlAt }}
{VIEW_FACE_MACRO}
camera {{ mesh_camera {{ 1 0 mesh {{
  {chr(10).join(faces)}
}} }} location <0, 0, 0> direction <0, 0, 1> }}
"""
    row = _render(tmp_path, scene, len(faces))
    pixel = {label: row[k] for k, label in enumerate(labels)}
    ones, zeros = np.ones(3), np.zeros(3)
    print()
    for theta, phi in VIEWS:
        print(
            f"zenith {theta:2d} azimuth {phi:3d}: reflector from above {pixel['R', True, theta][0]:.6g}, "
            f"transmitter from below {pixel['T', False, theta][0]:.6g}, "
            f"Phong control {pixel['C', True, theta][0]:.6g} (cos {np.cos(np.radians(theta)):.6g})"
        )
    for k, (name, down, theta) in enumerate(labels):
        value = row[k]
        if name == "C":
            if down:  # the control's radiance follows the view angle
                expected = np.cos(np.radians(theta))
                assert np.allclose(value, expected, rtol=HALF_REL, atol=0), (theta, value)
            else:
                assert np.array_equal(value, zeros), ("control from below", theta)
        elif (name == "R") == down:  # lit side for R, dark side for T
            # Lambertian: radiance independent of the view angle, and equal to
            # the nadir value 1.0 exactly (see the batch scene test).
            assert np.array_equal(value, ones), (name, down, theta, value)
        else:
            # Wrong side: the reflector seen from below, the transmitter from
            # above, return nothing.
            assert np.array_equal(value, zeros), (name, down, theta, value)


# --------------------------------------------------------------------------
# 4. Calibration: raw POV-Ray media are 4x, the project's slab 1x.
# --------------------------------------------------------------------------

# Raw POV-Ray settings, modelled on leaf_slab.inc: scattering colour TauS / Div
# with extinction Ext.  (Div, Ext) = (1, 1) is POV-Ray's plain use of media.
RAW_SLAB_MACRO = """
#macro RawSlab(TauA, TauS, G, Div, Ext)
  box {
    <-LeafWidth / 2, 0, -LeafWidth / 2>, <LeafWidth / 2, 1, LeafWidth / 2>
    pigment { rgbt 1 }
    finish { ambient 0 diffuse 0 specular 0 }
    hollow
    interior {
      media {
        method MediaMethod
        intervals MediaIntervals
        samples MediaSamples, MediaSamples
        jitter 0
        absorption rgb TauA
        scattering { 5, rgb TauS / Div eccentricity G extinction Ext }
      }
    }
  }
#end
"""

#: Per-channel optical thicknesses of the thin slab: tau = 0.05 on every
#: channel, albedos 0.8, 1.0 and 0.2.
THIN_A = np.array([0.01, 0.0, 0.04])
THIN_S = np.array([0.04, 0.05, 0.01])
THICK_SCALE = 100.0  # the same albedos at tau = 5
G = 0.3


def _vector(values) -> str:
    return "<" + ", ".join(repr(float(v)) for v in values) + ">"


def test_raw_media_give_four_times_the_closed_form_and_the_project_slab_one(tmp_path):
    """Leaf/white ratio over the closed form, one tile per variant, one render.

    Tiles: 0 raw (sigma_s, extinction 1) at tau = 0.05; 1 the project's
    LeafSlab at tau = 0.05; 2 sigma_s / 4 without `extinction 4` at tau 0.05;
    3 raw and 4 LeafSlab at tau = 5; 5 and 6 the two whites.

    Extinction: POV-Ray's scattering extinction is colour * extinction, so the
    raw slab's extinction sigma_s * 1 equals the project's (sigma_s / 4) * 4:
    the two differ only by the 4x in-scattering, at every thickness, which tile
    3 checks at tau = 5 (ratio 4 there too).  What dropping `extinction 4`
    alone would cost (tile 2): extinction tau_a + tau_s / 4 instead of tau;
    at tau = 0.05 that raises R and T by 3.0 to 3.8% (albedo 0.8 to 1.0),
    0.75% at albedo 0.2, matched by the closed form with that extinction.
    """
    tiles = [
        f"RawSlab({_vector(THIN_A)}, {_vector(THIN_S)}, {G}, 1, 1)",
        f"LeafSlab({_vector(THIN_A)}, {_vector(THIN_S)}, {G})",
        f"RawSlab({_vector(THIN_A)}, {_vector(THIN_S)}, {G}, 4, 1)",
        f"RawSlab({_vector(THIN_A * THICK_SCALE)}, {_vector(THIN_S * THICK_SCALE)}, {G}, 1, 1)",
        f"LeafSlab({_vector(THIN_A * THICK_SCALE)}, {_vector(THIN_S * THICK_SCALE)}, {G})",
        "WhiteReflector",
        "WhiteTransmitter",
    ]
    objects = "\n".join(f"object {{ {t} translate <{k}, 0, 0> }}" for k, t in enumerate(tiles))
    faces = "\n".join(
        f"DetectorFace(<{k}, 1.1, 0>, true) DetectorFace(<{k}, -0.1, 0>, false)" for k in range(len(tiles))
    )
    scene = f"""#version 3.7;
#include "sun.inc"
#include "leaf_slab.inc"
#include "white_reflector.inc"
#include "white_transmitter.inc"
#include "nadir_detector.inc"
global_settings {{ assumed_gamma 1.0 ambient_light 0 max_trace_level 8 }}
background {{ rgb 0 }}
{RAW_SLAB_MACRO}
{objects}
camera {{ mesh_camera {{ 1 0 mesh {{
{faces}
}} }} location <0, 0, 0> direction <0, 0, 1> }}
"""
    row = _render(tmp_path, scene, 2 * len(tiles))
    white_r, white_t = row[2 * 5], row[2 * 6 + 1]
    assert np.array_equal(white_r, np.ones(3)) and np.array_equal(white_t, np.ones(3))

    def ratios(tile, params):
        exact = slab_single_scattering(params)
        return (
            row[2 * tile] / white_r / exact.reflectance,
            row[2 * tile + 1] / white_t / exact.transmittance,
        )

    thin = LeafParams(THIN_A, THIN_S, G)
    thick = LeafParams(THIN_A * THICK_SCALE, THIN_S * THICK_SCALE, G)
    # Budget: half rounding of the leaf pixel (2**-11; whites are exactly 1)
    # plus the measured discretisation (1.3e-5 at tau <= 2, 4.7e-5 at tau = 5),
    # each with a 2x margin.
    thin_tol = HALF_REL + 2.6e-5
    thick_tol = HALF_REL + 1e-4
    print()
    for tile, params, factor, tol, label in (
        (0, thin, 4.0, thin_tol, "raw, tau 0.05"),
        (1, thin, 1.0, thin_tol, "project, tau 0.05"),
        (3, thick, 4.0, thick_tol, "raw, tau 5"),
        (4, thick, 1.0, thick_tol, "project, tau 5"),
    ):
        r, t = ratios(tile, params)
        print(f"{label}: leaf/white over closed form R {np.round(r, 5)}, T {np.round(t, 5)}")
        assert np.allclose(r, factor, rtol=tol, atol=0), (label, r)
        assert np.allclose(t, factor, rtol=tol, atol=0), (label, t)

    # Tile 2: sigma_s / 4 without `extinction 4` is 4x the closed form of a slab
    # with scattering depth tau_s / 4 (in-scattering tau_s, extinction tau_a + tau_s / 4).
    low_extinction = LeafParams(THIN_A, THIN_S / 4, G)
    r, t = ratios(2, low_extinction)
    assert np.allclose(r, 4.0, rtol=thin_tol, atol=0), r
    assert np.allclose(t, 4.0, rtol=thin_tol, atol=0), t
    r_cal, t_cal = ratios(2, thin)  # the same pixels against the calibrated closed form
    print(f"sigma_s/4 without extinction 4, tau 0.05: R {np.round(r_cal, 5)}, T {np.round(t_cal, 5)} x closed form")
    assert np.all(r_cal > 1.0 + 5 * thin_tol) and np.all(t_cal > 1.0 + 5 * thin_tol)

    # The project's scene through forward(): the same 1x values, to the bit
    # (same macro, tiles independent of position).
    result = forward(thin, cache=RenderCache(tmp_path / "cache"), workers=1)
    assert np.array_equal(result.reflectance, row[2] / white_r)
    assert np.array_equal(result.transmittance, row[3] / white_t)
