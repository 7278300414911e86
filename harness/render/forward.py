"""Forward model: leaf parameters -> POV-Ray batch renders -> calibrated R and T.

``forward(params)`` packs N parameter sets three to a tile (one per colour
channel), cuts the tiles into renders of ``TILES_PER_RENDER`` tiles each (fixed,
so the renders and their cache keys do not depend on the number of workers or on
where they run), renders each as a frame of a long-lived POV-Ray process
(:mod:`harness.render.server`; a one-shot process's start costs about 0.65 s of
wall time, mostly waiting, a media tile about 0.4 ms of CPU) on a
:mod:`harness.render.backend` (in process, a local Dask cluster, or a remote one), and
divides each leaf pixel by the white reference pixel of the same render and
channel.
"""

from __future__ import annotations

import functools
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.progress import NO_PROGRESS, Progress
from harness.render import povray
from harness.render.backend import Backend, get_backend, map_renders
from harness.render.cache import RenderCache, cache_key, default_cache_dir
from harness.render.multiple_scattering import OrdersQuality, SuccessiveOrdersResult, successive_orders
from harness.model.params import LeafParams, ParameterError
from harness.model.result import ReflectanceTransmittance
from harness.scene.batch import (
    BATCH_SCENE,
    SCENE_DIR,
    MediaQuality,
    Tiles,
    batch_include,
    image_size,
    pack_tiles,
    scene_files_digest,
)

__all__ = [
    "DETECTORS",
    "ForwardResult",
    "RenderRecord",
    "SCATTERING_MODELS",
    "SPLIT_MIN_TILES",
    "SPLIT_RENDERS",
    "TILES_PER_RENDER",
    "WHITE_TOLERANCE",
    "calibrate",
    "forward",
    "render_batch_image",
]

#: Tiles (of up to three sets) per render, whatever the backend and worker count.
#: A render costs about 0.65 s of POV-Ray start-up (mostly waiting) plus 0.4 ms of
#: CPU per tile: 2000 tiles make the start-up under half of a render's wall time
#: and 10,000 sets still two to five renders; 100,000 sets make 17 to 50.  On
#: 2 cores (benchmarks/scaling.py --sweep) 2000 was 0-15% faster than 1000 and
#: within 10% of the former one-render-per-CPU split.  Changing it changes every
#: cache key.
TILES_PER_RENDER = 2000
#: A mid-size batch is still cut into this many renders (of at least SPLIT_MIN_TILES
#: tiles): an optimiser's call of 1,000-2,000 tiles would otherwise be one render on
#: one core (one leaf's inversion at 1 nm, benchmarks/inversion_speed.py, 2 cores:
#: 37.2 s -> 32.0 s; 6 renders of at least 150 tiles were no faster).
SPLIT_RENDERS = 4
SPLIT_MIN_TILES = 250
SCATTERING_MODELS = ("single", "multiple")
#: Largest departure of a white reference from 1.0: one half-float step.
WHITE_TOLERANCE = 2.0**-11
DETECTORS = ("nadir", "hemispherical")


@dataclass(frozen=True)
class RenderRecord:
    """Provenance of one batch render."""

    cache_key: str
    sets: int
    cached: bool
    wall_s: float


@dataclass(frozen=True)
class ForwardResult(ReflectanceTransmittance):
    """Reflectance and transmittance factors with the renders that produced them.

    ``multiple_scattering`` holds the successive orders (their convergence and
    both detectors) when ``forward(..., scattering="multiple")`` made them.
    """

    renders: tuple[RenderRecord, ...] = field(default=())
    multiple_scattering: SuccessiveOrdersResult | None = None


def forward(
    params: LeafParams,
    quality: MediaQuality = MediaQuality(),
    *,
    cache: RenderCache | None = None,
    workers: int | None = None,
    timeout_s: float = 600.0,
    progress: Progress = NO_PROGRESS,
    scheduler: str | None = None,
    backend: Backend | None = None,
    scattering: str = "single",
    detector: str = "nadir",
    orders: OrdersQuality = OrdersQuality(),
) -> ForwardResult:
    """Reflectance and transmittance factors of N leaf slabs, rendered by POV-Ray.

    ``scattering="single"`` is POV-Ray's media as they are; ``"multiple"`` adds
    the successive orders of :mod:`harness.render.multiple_scattering` (orders 2 and
    up; ``orders`` sets their discretisation).  ``detector="nadir"`` is
    HyperBlend's cameras (radiance along the normal over a white reference's);
    ``"hemispherical"`` is an integrating sphere's (reflected and diffusely
    transmitted flux over the incident flux), multiple scattering only.

    Results, cache keys and render records do not depend on ``workers``,
    ``scheduler`` or ``backend``: only on the parameters, ``quality``, the
    scene files and the POV-Ray version.

    Parameters
    ----------
    params : the N slabs.
    quality : media sampling settings.
    cache : render cache; default :func:`harness.render.cache.default_cache_dir`.  On a
        remote cluster it is the workers' path (see :mod:`harness.render.backend`).
    workers : local worker processes, each running
        :data:`harness.render.backend.RENDERS_PER_WORKER` POV-Ray processes at once;
        default the number of CPUs.
    timeout_s : wall-clock limit of one POV-Ray process, s.
    progress : counts the first-order batch renders done, then the slabs whose
        successive orders finished (:mod:`harness.progress`).
    scheduler : a Dask scheduler address, default ``$POVLEAF_SCHEDULER``; see
        :func:`harness.render.backend.get_backend`.
    backend : an open :class:`harness.render.backend.Backend` to run on (it stays open);
        overrides ``workers`` and ``scheduler``.
    """
    if scattering not in SCATTERING_MODELS:
        raise ParameterError(f"scattering must be one of {SCATTERING_MODELS}, got {scattering!r}")
    if detector not in DETECTORS:
        raise ParameterError(f"detector must be one of {DETECTORS}, got {detector!r}")
    if detector == "hemispherical" and scattering == "single":
        raise ParameterError("the hemispherical detector comes with scattering='multiple' only")
    cache = cache if cache is not None else RenderCache(default_cache_dir())
    tiles = pack_tiles(params)
    chunks = _chunks(tiles.tile_count)
    task = functools.partial(_render_tiles, quality=quality, cache=cache, timeout_s=timeout_s)
    items = [tiles[sl] for sl in chunks]
    labels = [f"render {k + 1} of {len(chunks)} (tiles {sl.start}-{sl.stop - 1})" for k, sl in enumerate(chunks)]
    def run_on(on: Backend) -> ForwardResult:
        progress.start(len(items), "renders")
        try:
            parts = map_renders(on, task, items, labels=labels, progress=progress)
        finally:
            progress.close()
        reflectance = np.empty(len(params))
        transmittance = np.empty(len(params))
        for chunk, (values, _) in zip(chunks, parts):
            index = tiles.index[chunk]
            filled = index >= 0
            reflectance[index[filled]] = values["reflectance"][filled]
            transmittance[index[filled]] = values["transmittance"][filled]
        records = tuple(record for _, record in parts)
        if scattering == "single":
            return ForwardResult(reflectance, transmittance, records)
        higher = successive_orders(params, orders, cache=cache, timeout_s=timeout_s, backend=on, progress=progress)
        if detector == "hemispherical":
            return ForwardResult(higher.hemispherical.reflectance, higher.hemispherical.transmittance, records,
                                 higher)
        return ForwardResult(reflectance + higher.nadir.reflectance, transmittance + higher.nadir.transmittance,
                             records, higher)

    if backend is not None:
        return run_on(backend)
    # multiple scattering is many short rounds of renders: on one machine they run in process
    # (a LocalCluster would add only its start-up); a scheduler, when named, takes them all
    with get_backend(scheduler, workers, tasks=len(chunks), cluster=scattering == "single") as own:
        return run_on(own)


def _chunks(tile_count: int, per_chunk: int | None = None) -> list[slice]:
    """Contiguous tile ranges of sizes differing by at most one: the fewest of at most
    ``per_chunk`` (default TILES_PER_RENDER) tiles, but at least SPLIT_RENDERS of at
    least SPLIT_MIN_TILES where the batch allows.  2,001 tiles are two renders of
    about 1,000, not one of 2,000 and one of a tile; 1,000 tiles are four of 250
    that run side by side instead of one render on one core.  The split depends on
    the tile count only, so cache keys stay the same on any machine."""
    per_chunk = per_chunk or TILES_PER_RENDER
    count = max(-(-tile_count // per_chunk), min(SPLIT_RENDERS, tile_count // SPLIT_MIN_TILES))
    bounds = [round(k * tile_count / count) for k in range(count + 1)] if count else [0]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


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
            mesh_row=True,  # nadir_detector.inc: pixel k is mesh_camera face k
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
    # the whites render to exactly 1.0 (half floats hold it exactly); anything else
    # means the scene or POV-Ray changed, and nothing rendered with it is cached
    if np.abs(white_r - 1.0).max() > WHITE_TOLERANCE or np.abs(white_t - 1.0).max() > WHITE_TOLERANCE:
        raise povray.PovrayError(f"white references rendered {white_r}, {white_t}: expected 1.0")
    return {
        "reflectance": row[0 : 2 * n : 2] / white_r,
        "transmittance": row[1 : 2 * n : 2] / white_t,
        "white_reflector": white_r,
        "white_transmitter": white_t,
    }
