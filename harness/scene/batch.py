"""Batch scene: pack leaf parameter sets into POV-Ray tiles and write the numbers include.

The scene logic lives in ``povscenes/leaf_batch.pov``; this module only writes
``batch.inc``, a file of ``#declare`` lines whose every value is a float that
passed :class:`harness.model.params.LeafParams` validation, formatted by Python.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.model.params import LeafParams, ParameterError

__all__ = [
    "BATCH_SCENE",
    "CHANNELS",
    "MediaQuality",
    "SCENE_DIR",
    "Tiles",
    "batch_include",
    "image_size",
    "number",
    "pack_tiles",
    "scene_files_digest",
]

#: The scene files: ``$POVLEAF_SCENES``, else ``povscenes/`` of the checkout this
#: package runs from (install it editable, ``pip install -e .``).
SCENE_DIR = Path(os.environ.get("POVLEAF_SCENES", Path(__file__).resolve().parents[2] / "povscenes"))
BATCH_SCENE = "leaf_batch.pov"
CHANNELS = 3  # POV-Ray colours are rgb: three leaves per tile


@dataclass(frozen=True)
class MediaQuality:
    """POV-Ray media sampling settings (deterministic: jitter is always 0).

    The defaults were chosen from the discretisation study in
    ``benchmarks/media_convergence.py`` (see README, "Numerical accuracy").
    """

    method: int = 2
    intervals: int = 100
    samples: int = 3
    aa_level: int = 1

    def __post_init__(self):
        limits = {"method": (1, 3), "intervals": (1, 256), "samples": (1, 1000), "aa_level": (1, 8)}
        for name, (low, high) in limits.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ParameterError(f"media {name} must be an integer, got {value!r}")
            if not low <= value <= high:
                raise ParameterError(f"media {name} must lie in [{low}, {high}], got {value}")


@dataclass(frozen=True)
class Tiles:
    """Parameter sets packed up to three to a tile, one per colour channel.

    ``index[t, c]`` is the parameter set on tile t, channel c, or -1 for an
    empty (zero media) channel.  The three channels of a tile share one
    asymmetry, because POV-Ray's phase function is per media, not per channel.
    """

    absorption_depth: np.ndarray  # (tiles, 3), unitless
    scattering_depth: np.ndarray  # (tiles, 3), unitless
    asymmetry: np.ndarray  # (tiles,)
    index: np.ndarray  # (tiles, 3), int

    @property
    def tile_count(self) -> int:
        return self.index.shape[0]

    def __getitem__(self, tiles: slice) -> "Tiles":
        return Tiles(
            self.absorption_depth[tiles],
            self.scattering_depth[tiles],
            self.asymmetry[tiles],
            self.index[tiles],
        )


def pack_tiles(params: LeafParams) -> Tiles:
    """Pack sets of equal g three to a tile, in order of g then of input position.

    A set's rendered value depends only on its own parameters: the channels of a
    tile are independent (tests/test_single_scattering_render.py), so packing never changes results.
    """
    order = np.argsort(params.g, kind="stable")
    rows = []
    for run in np.split(order, np.flatnonzero(np.diff(params.g[order])) + 1):
        for start in range(0, run.size, CHANNELS):
            row = np.full(CHANNELS, -1)
            members = run[start : start + CHANNELS]
            row[: members.size] = members
            rows.append(row)
    index = np.array(rows, dtype=np.int64)
    filled = index >= 0
    absorption = np.where(filled, params.absorption_depth[index], 0.0)
    scattering = np.where(filled, params.scattering_depth[index], 0.0)
    return Tiles(absorption, scattering, params.g[index[:, 0]], index)


def batch_include(tiles: Tiles, quality: MediaQuality) -> str:
    """Text of ``batch.inc``: only ``#declare`` lines of numbers."""
    lines = [
        "// batch.inc -- written by harness.scene.batch from validated numbers; do not edit.",
        f"#declare TileCount = {tiles.tile_count};",
        f"#declare MediaMethod = {quality.method};",
        f"#declare MediaIntervals = {quality.intervals};",
        f"#declare MediaSamples = {quality.samples};",
        f"#declare MediaAALevel = {quality.aa_level};",
    ]
    for name, values in (
        ("AbsorptionDepth", tiles.absorption_depth),
        ("ScatteringDepth", tiles.scattering_depth),
    ):
        rows = ",\n".join("  <" + ", ".join(number(v) for v in row) + ">" for row in values)
        lines.append(f"#declare {name} = array[{tiles.tile_count}] {{\n{rows}\n}};")
    values = ",\n".join("  " + number(v) for v in tiles.asymmetry)
    lines.append(f"#declare Asymmetry = array[{tiles.tile_count}] {{\n{values}\n}};")
    return "\n".join(lines) + "\n"


def image_size(tiles: Tiles) -> tuple[int, int]:
    """(width, height) of the batch image: two pixels per tile plus the two whites."""
    return 2 * (tiles.tile_count + 2), 1


def scene_files_digest(scene_dir: Path = SCENE_DIR, required: str = BATCH_SCENE) -> dict[str, str]:
    """SHA-256 of every scene file in ``scene_dir`` (not its sub-folders), by name: part of each
    render's cache key.  ``required`` is the file whose absence means a wrong folder."""
    if not (scene_dir / required).is_file():
        raise FileNotFoundError(
            f"scene {required} not found in {scene_dir}: run from a checkout with the package "
            "installed editable (pip install -e .), or set POVLEAF_SCENES to the povscenes folder"
        )
    return {
        path.name: hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(scene_dir.glob("*"))
        if path.suffix in (".pov", ".inc")
    }


def number(value: float) -> str:
    """A float as POV-Ray reads it, round-trip exact; refuses anything non-finite."""
    value = float(value)
    if not np.isfinite(value):
        raise ParameterError(f"non-finite value {value!r} cannot enter a scene")
    return repr(value)
