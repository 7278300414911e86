"""Content-addressed cache of render results.

A key is the SHA-256 of everything that determines a render's pixels: the scene
files' hashes, the generated include, the image size and the POV-Ray version.
Entries are written to a temporary file and renamed into place, so a reader sees
a whole entry or none, and two runs sharing a cache cannot corrupt it.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def default_cache_dir() -> Path:
    """``$POVLEAF_CACHE``, else ``$XDG_CACHE_HOME/povleaf``, else ``~/.cache/povleaf``."""
    if "POVLEAF_CACHE" in os.environ:
        return Path(os.environ["POVLEAF_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "povleaf"


def cache_key(description: dict) -> str:
    """SHA-256 of a JSON-serialisable description (keys sorted)."""
    text = json.dumps(description, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class RenderCache:
    """Arrays by key, as ``<root>/<key[:2]>/<key>.npz``."""

    def __init__(self, root: Path | str):
        self.root = Path(root)

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.npz"

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        path = self._path(key)
        try:
            with np.load(path) as data:
                return {name: data[name] for name in data.files}
        except (FileNotFoundError, ValueError, OSError, EOFError):
            return None  # absent or unreadable: render again, then overwrite

    def put(self, key: str, arrays: dict[str, np.ndarray]) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as stream:
                np.savez(stream, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
