"""Forward model: leaf parameters -> POV-Ray batch renders -> calibrated R and T.

``forward(params)`` packs N parameter sets three to a tile (one per colour
channel), splits them into one batch per worker, renders each batch in one
POV-Ray process (the process start costs about 0.65 s of wall time, a media
pixel about 30 microseconds), and divides each leaf pixel by the white reference
pixel of the same render and channel.
"""

from __future__ import annotations

import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import povray
from .cache import RenderCache, cache_key, default_cache_dir
from .params import LeafParams
from .result import ReflectanceTransmittance
from .scene import (
    BATCH_SCENE,
    SCENE_DIR,
    MediaQuality,
    Tiles,
    batch_include,
    image_size,
    pack_tiles,
    scene_files_digest,
)

#: Largest batch per render (tiles of three sets); keeps parse time and memory moderate.
MAX_TILES_PER_RENDER = 10_000


@dataclass(frozen=True)
class RenderRecord:
    """Provenance of one batch render."""

    cache_key: str
    sets: int
    cached: bool
    wall_s: float


@dataclass(frozen=True)
class ForwardResult(ReflectanceTransmittance):
    """Reflectance and transmittance factors with the renders that produced them."""

    renders: tuple[RenderRecord, ...] = field(default=())


def forward(
    params: LeafParams,
    quality: MediaQuality = MediaQuality(),
    *,
    cache: RenderCache | None = None,
    workers: int | None = None,
    timeout_s: float = 600.0,
    progress: Callable[[int, int], None] | None = None,
) -> ForwardResult:
    """Nadir reflectance and transmittance factors of N leaf slabs, rendered by POV-Ray.

    Parameters
    ----------
    params : the N slabs.
    quality : media sampling settings.
    cache : render cache; default :func:`harness.cache.default_cache_dir`.
    workers : POV-Ray processes at once; default the number of CPUs.
    timeout_s : wall-clock limit of one POV-Ray process, s.
    progress : called as ``progress(renders_done, renders_total)``.
    """
    cache = cache if cache is not None else RenderCache(default_cache_dir())
    workers = workers or os.cpu_count() or 1
    tiles = pack_tiles(params)
    chunks = _chunks(tiles.tile_count, workers)
    with ThreadPoolExecutor(max_workers=min(workers, len(chunks))) as pool:
        futures = [pool.submit(_render_tiles, tiles[sl], quality, cache, timeout_s) for sl in chunks]
        for done, _ in enumerate(as_completed(futures), start=1):
            if progress is not None:
                progress(done, len(futures))
        parts = [future.result() for future in futures]
    reflectance = np.empty(len(params))
    transmittance = np.empty(len(params))
    for chunk, (values, _) in zip(chunks, parts):
        index = tiles.index[chunk]
        filled = index >= 0
        reflectance[index[filled]] = values["reflectance"][filled]
        transmittance[index[filled]] = values["transmittance"][filled]
    return ForwardResult(reflectance, transmittance, tuple(record for _, record in parts))


def _chunks(tile_count: int, workers: int) -> list[slice]:
    """Contiguous tile ranges: one per worker, none above MAX_TILES_PER_RENDER."""
    per_chunk = min(MAX_TILES_PER_RENDER, -(-tile_count // workers))
    return [slice(start, min(start + per_chunk, tile_count)) for start in range(0, tile_count, per_chunk)]


def _render_tiles(
    tiles: Tiles, quality: MediaQuality, cache: RenderCache, timeout_s: float
) -> tuple[dict[str, np.ndarray], RenderRecord]:
    """Calibrated (tiles, 3) R and T of one batch render, from the cache when there."""
    include = batch_include(tiles, quality)
    width, height = image_size(tiles)
    key = cache_key(
        {
            "scene": BATCH_SCENE,
            "scene_files": scene_files_digest(SCENE_DIR),
            "batch_include": include,
            "image": [width, height],
            "povray": povray.povray_version(),
        }
    )
    start = time.perf_counter()
    values = cache.get(key)
    cached = values is not None
    if not cached:
        with tempfile.TemporaryDirectory(prefix="povleaf-") as workdir:
            image = render_batch_image(tiles, include, Path(workdir), timeout_s)
        values = calibrate(image, tiles.tile_count)
        cache.put(key, values)
    return values, RenderRecord(key, int((tiles.index >= 0).sum()), cached, time.perf_counter() - start)


def render_batch_image(tiles: Tiles, include: str, workdir: Path, timeout_s: float = 600.0) -> np.ndarray:
    """Raw (1, width, 3) image of ``leaf_batch.pov`` for ``tiles``, rendered in ``workdir``.

    ``include`` is ``batch_include(tiles, quality)``, the text that also keys the cache.
    """
    width, height = image_size(tiles)
    (workdir / "batch.inc").write_text(include)
    return povray.render(
        povray.RenderJob(
            scene=SCENE_DIR / BATCH_SCENE,
            workdir=workdir,
            width=width,
            height=height,
            library_paths=(SCENE_DIR,),
            timeout_s=timeout_s,
        )
    )


def calibrate(image: np.ndarray, tile_count: int) -> dict[str, np.ndarray]:
    """Leaf pixels divided by the white reference pixels of the same channel.

    Pixel 2i of the single image row is tile i seen from above, 2i+1 from below;
    tiles ``tile_count`` and ``tile_count + 1`` are the reflectance and
    transmittance whites.  Returns (tiles, 3) arrays and the two whites.
    """
    row = image[0]
    n = tile_count
    white_r = row[2 * n]
    white_t = row[2 * (n + 1) + 1]
    if not (white_r > 0).all() or not (white_t > 0).all():
        raise povray.PovrayError(f"white references rendered {white_r}, {white_t}: not lit")
    return {
        "reflectance": row[0 : 2 * n : 2] / white_r,
        "transmittance": row[1 : 2 * n : 2] / white_t,
        "white_reflector": white_r,
        "white_transmitter": white_t,
    }
