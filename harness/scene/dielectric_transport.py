"""Transport scene of a slab with dielectric faces: the numbers include.

The scene logic lives in ``povscenes/dielectric/ms_transport_dielectric.pov``; this
module writes its ``transport.inc`` (``#declare`` lines of numbers only).  A *tile*
is one leaf slab (three leaves, one per colour channel) and one propagation
direction: the source of light travelling in that direction (``source_odd``) and in
its mirror image (``source_even``), which a ray meets alternately as the faces
reflect it.  A *ray* measures the radiance travelling in its tile's direction at
one depth node inside the slab (it starts in a cavity), or the radiance leaving a
face into air (it starts outside).
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from harness.model.params import ParameterError
from harness.scene.batch import SCENE_DIR, MediaQuality, number
from harness.scene.transport import declare_floats, declare_per_tile_vectors, declare_vectors

__all__ = [
    "CAVITY_RADIUS",
    "DIELECTRIC_SCENE",
    "DielectricTransportBatch",
    "dielectric_transport_include",
]

#: The scene, in a folder of its own so that its files key only its own renders.
DIELECTRIC_SCENE = SCENE_DIR / "dielectric" / "ms_transport_dielectric.pov"
#: Radius of the cavity an inside ray starts in (slab thickness 1).  POV-Ray 3.7
#: skips a surface closer than about 1e-4 to a ray's origin: at 1e-5 every inside
#: ray missed its cavity's wall and at 1e-4 two in ten did; none did at 2e-4 or more.
CAVITY_RADIUS = 5e-4


@dataclass(frozen=True)
class DielectricTransportBatch:
    """Everything one transport render needs, as arrays of validated numbers.

    Heights are in units of the slab thickness (0 = bottom, 1 = top; a height given
    twice is the interface of two layers), extinction in 1/thickness at every height,
    sources in radiance per unit thickness of path, ``leg_width`` the tangent of each
    tile's direction (scene units along x per unit of height).
    """

    face_index: float
    heights: np.ndarray  # (K,) non-decreasing, within (0, 1)
    extinction: np.ndarray  # (tiles, K, 3)
    leg_width: np.ndarray  # (tiles,)
    source_odd: np.ndarray  # (tiles, K, 3)
    source_even: np.ndarray  # (tiles, K, 3)
    ray_tile: np.ndarray  # (rays,) int
    ray_inside: np.ndarray  # (rays,) bool: starts in a cavity inside the slab
    ray_x_min: np.ndarray  # (rays,) scene units, the ray's slab copy along x
    ray_x_max: np.ndarray  # (rays,)
    ray_origin: np.ndarray  # (rays, 3)
    ray_direction: np.ndarray  # (rays, 3) unit vectors

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            value = np.asarray(getattr(self, name))
            if value.dtype != bool and not np.isfinite(value).all():
                raise ParameterError(f"dielectric transport batch {name} has non-finite values")
        if not 1.0 <= self.face_index <= 3.0:
            raise ParameterError(f"face index must lie in [1, 3], got {self.face_index}")
        if np.any(np.diff(self.heights) < 0) or np.any(np.diff(self.heights)[1:] + np.diff(self.heights)[:-1] == 0):
            raise ParameterError("heights must not decrease, and no height may appear three times")
        if (self.extinction < 0).any() or (self.leg_width <= 0).any():
            raise ParameterError("extinction must be >= 0 and every leg width > 0")
        if not (self.ray_x_min < self.ray_x_max).all():
            raise ParameterError("every ray's slab needs x_min < x_max")

    @property
    def ray_count(self) -> int:
        return int(self.ray_tile.size)


def dielectric_transport_include(batch: DielectricTransportBatch, quality: MediaQuality) -> str:
    """Text of the scene's ``transport.inc``: only ``#declare`` lines of numbers."""
    tiles = batch.source_odd.shape[0]
    lines = [
        "// transport.inc -- written by harness.scene.dielectric_transport from validated numbers; do not edit.",
        f"#declare TileCount = {tiles};",
        f"#declare FaceIndex = {number(batch.face_index)};",
        f"#declare CavityRadius = {number(CAVITY_RADIUS)};",
        f"#declare MediaIntervals = {quality.intervals};",
        f"#declare MediaSamples = {quality.samples};",
        declare_floats("SourceHeight", batch.heights),
        declare_per_tile_vectors("Extinction", batch.extinction),
        declare_floats("LegWidth", batch.leg_width),
        declare_per_tile_vectors("SourceOdd", batch.source_odd),
        declare_per_tile_vectors("SourceEven", batch.source_even),
        f"#declare RayCount = {batch.ray_count};",
        "#declare RayTile = array[%d] { %s };" % (batch.ray_count, ", ".join(str(int(t)) for t in batch.ray_tile)),
        "#declare RayInside = array[%d] { %s };" % (batch.ray_count, ", ".join(str(int(bool(t))) for t in batch.ray_inside)),
        declare_floats("RayXMin", batch.ray_x_min),
        declare_floats("RayXMax", batch.ray_x_max),
        declare_vectors("RayOrigin", batch.ray_origin),
        declare_vectors("RayDirection", batch.ray_direction),
    ]
    return "\n".join(lines) + "\n"

