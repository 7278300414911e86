"""Transport scene: emission slabs and detector rays for one order of scattering.

The scene logic lives in ``povscenes/ms_transport.pov``; this module writes its
``transport.inc``, a file of ``#declare`` lines of numbers only
(:func:`harness.render.transport.render_transport` renders it).
A *tile* is one leaf slab (three leaves, one per colour channel) emitting the
source of one propagation direction; a *ray* measures the radiance arriving at
one depth node of one tile in that direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.model.params import ParameterError
from harness.scene.batch import MediaQuality, number

__all__ = ["RAY_GAP", "TRANSPORT_SCENE", "TransportBatch", "declare_floats", "declare_per_tile_vectors", "declare_vectors", "transport_include"]

TRANSPORT_SCENE = "ms_transport.pov"
#: Scene units between a detector ray's origin and the face of its slab.
RAY_GAP = 1e-6


@dataclass(frozen=True)
class TransportBatch:
    """Everything one transport render needs, as arrays of validated numbers.

    Heights are in units of the slab thickness (0 = bottom, 1 = top), extinction
    in 1/thickness, sources in radiance per unit thickness of path.
    """

    heights: np.ndarray  # (K,) increasing, 0 .. 1
    extinction: np.ndarray  # (tiles, 3)
    source: np.ndarray  # (tiles, K, 3)
    ray_tile: np.ndarray  # (rays,) int
    ray_bottom: np.ndarray  # (rays,) height where the ray's slab copy starts
    ray_top: np.ndarray  # (rays,) height where it ends
    ray_half_width: np.ndarray  # (rays,) scene units
    ray_origin: np.ndarray  # (rays, 3)
    ray_direction: np.ndarray  # (rays, 3) unit vectors

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            value = np.asarray(getattr(self, name))
            if not np.isfinite(value).all():
                raise ParameterError(f"transport batch {name} has non-finite values")
        if (self.extinction < 0).any():
            raise ParameterError("transport batch extinction must be >= 0")
        if not (self.ray_bottom < self.ray_top).all():
            raise ParameterError("every ray's slab needs bottom < top")

    @property
    def ray_count(self) -> int:
        return int(self.ray_tile.size)


def transport_include(batch: TransportBatch, quality: MediaQuality) -> str:
    """Text of ``transport.inc``: only ``#declare`` lines of numbers."""
    tiles, nodes = batch.source.shape[:2]
    floats, vectors = declare_floats, declare_vectors
    source_rows = declare_per_tile_vectors("Source", batch.source)
    lines = [
        "// transport.inc -- written by harness.scene.transport from validated numbers; do not edit.",
        f"#declare TileCount = {tiles};",
        f"#declare MediaIntervals = {quality.intervals};",
        f"#declare MediaSamples = {quality.samples};",
        floats("SourceHeight", batch.heights),
        vectors("Extinction", batch.extinction),
        source_rows,
        f"#declare RayCount = {batch.ray_count};",
        "#declare RayTile = array[%d] { %s };" % (batch.ray_count, ", ".join(str(int(t)) for t in batch.ray_tile)),
        floats("RayBottom", batch.ray_bottom),
        floats("RayTop", batch.ray_top),
        floats("RayHalfWidth", batch.ray_half_width),
        vectors("RayOrigin", batch.ray_origin),
        vectors("RayDirection", batch.ray_direction),
    ]
    return "\n".join(lines) + "\n"


def declare_floats(name: str, values) -> str:
    """``#declare name = array[n] { ... };`` of validated floats."""
    body = ", ".join(number(v) for v in values)
    return f"#declare {name} = array[{len(values)}] {{ {body} }};"


def declare_vectors(name: str, rows) -> str:
    """``#declare name = array[n] { <...>, ... };`` of validated float vectors."""
    body = ",\n  ".join(_vector(row) for row in rows)
    return f"#declare {name} = array[{len(rows)}] {{\n  {body}\n}};"


def declare_per_tile_vectors(name: str, table) -> str:
    """``#declare name = array[tiles][nodes] { {<...>, ...}, ... };`` of validated float vectors."""
    tiles, nodes = len(table), len(table[0])
    rows = ",\n  ".join("{" + ", ".join(_vector(v) for v in tile) + "}" for tile in table)
    return f"#declare {name} = array[{tiles}][{nodes}] {{\n  {rows}\n}};"


def _vector(values) -> str:
    return "<" + ", ".join(number(v) for v in values) + ">"
