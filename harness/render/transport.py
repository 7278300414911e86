"""One transport render of the successive orders: ``transport.inc`` through POV-Ray, cached.

Two scenes: ``ms_transport.pov`` (index-matched faces) and
``dielectric/ms_transport_dielectric.pov`` (faces that refract and reflect).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from harness.render import povray
from harness.render.cache import RenderCache, cache_key
from harness.scene.batch import SCENE_DIR, MediaQuality, scene_files_digest
from harness.scene.dielectric_transport import (
    DIELECTRIC_SCENE,
    DielectricTransportBatch,
    dielectric_transport_include,
)
from harness.scene.transport import TRANSPORT_SCENE, TransportBatch, transport_include

__all__ = ["render_dielectric_transport", "render_transport"]


def render_transport(
    batch: TransportBatch, quality: MediaQuality, cache: RenderCache, timeout_s: float = 600.0
) -> np.ndarray:
    """(rays, 3) radiance each detector ray sees, from the cache when there."""
    include = transport_include(batch, quality)
    key = cache_key(
        {
            "scene": TRANSPORT_SCENE,
            "scene_files": scene_files_digest(SCENE_DIR),
            "transport_include": include,
            "povray": povray.povray_version(),
        }
    )
    return _rendered_row(SCENE_DIR / TRANSPORT_SCENE, include, batch.ray_count, key, cache, timeout_s)


def render_dielectric_transport(
    batch: DielectricTransportBatch, quality: MediaQuality, cache: RenderCache, timeout_s: float = 600.0
) -> np.ndarray:
    """(rays, 3) radiance each ray of a slab with dielectric faces sees, from the cache when there.

    A ray that leaves through a face reports what POV-Ray carries across it: the
    internal radiance times the Fresnel transmittance, without the 1/n**2 of the
    radiance's change of solid angle (the caller applies it).
    """
    include = dielectric_transport_include(batch, quality)
    key = cache_key(
        {
            "scene": f"{DIELECTRIC_SCENE.parent.name}/{DIELECTRIC_SCENE.name}",
            "scene_files": scene_files_digest(SCENE_DIR),
            "dielectric_scene_files": scene_files_digest(DIELECTRIC_SCENE.parent, required=DIELECTRIC_SCENE.name),
            "transport_include": include,
            "povray": povray.povray_version(),
        }
    )
    return _rendered_row(DIELECTRIC_SCENE, include, batch.ray_count, key, cache, timeout_s)


def _rendered_row(scene: Path, include: str, width: int, key: str, cache: RenderCache, timeout_s: float) -> np.ndarray:
    values = cache.get(key)
    if values is None:
        with tempfile.TemporaryDirectory(prefix="povleaf-ms-") as workdir:
            (Path(workdir) / "transport.inc").write_text(include)
            image = povray.render(
                povray.RenderJob(
                    scene=scene,
                    workdir=Path(workdir),
                    width=width,
                    height=1,
                    library_paths=tuple(dict.fromkeys((SCENE_DIR, scene.parent))),
                    timeout_s=timeout_s,
                )
            )
        values = {"radiance": image[0]}
        cache.put(key, values)
    return values["radiance"]
