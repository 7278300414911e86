"""One transport render of the successive orders: ``transport.inc`` through POV-Ray, cached."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from harness.render import povray
from harness.render.cache import RenderCache, cache_key
from harness.scene.batch import SCENE_DIR, MediaQuality, scene_files_digest
from harness.scene.transport import TRANSPORT_SCENE, TransportBatch, transport_include

__all__ = ["render_transport"]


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
    values = cache.get(key)
    if values is None:
        with tempfile.TemporaryDirectory(prefix="povleaf-ms-") as workdir:
            (Path(workdir) / "transport.inc").write_text(include)
            image = povray.render(
                povray.RenderJob(
                    scene=SCENE_DIR / TRANSPORT_SCENE,
                    workdir=Path(workdir),
                    width=batch.ray_count,
                    height=1,
                    library_paths=(SCENE_DIR,),
                    timeout_s=timeout_s,
                )
            )
        values = {"radiance": image[0]}
        cache.put(key, values)
    return values["radiance"]
