"""Content-addressed cache of render results.

A key is the SHA-256 of everything that determines a render's pixels: the scene
files' hashes, the generated include, the image size and the POV-Ray version.

Concurrency and crashes.  An entry is written to a hidden temporary file in its
final folder, flushed to disk, and renamed into place (``os.replace``, atomic on
POSIX), so a reader sees a whole entry or none; a process killed mid-write
leaves at most a ``.*.tmp`` file, which no reader opens and a later ``put``
removes.  Two runs that write the same key at once each rename a complete entry
of the same render (renders are deterministic), and the last rename wins: no
lock is needed for correctness, only the chance of rendering a batch twice.

Integrity.  An entry holds its own key (``__key__``); :meth:`RenderCache.get`
returns None, so the caller renders again and overwrites it, for an entry that
is missing, truncated, not a zip, fails a member's CRC-32, holds a pickled
object, was stored under another key, or holds a non-finite float.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np

from harness.tools import cache_dir

__all__ = ["RenderCache", "STALE_TEMPORARY_S", "cache_key", "default_cache_dir"]

#: A temporary entry file older than this [s] belongs to a writer that died.
STALE_TEMPORARY_S = 3600.0
_KEY_FIELD = "__key__"


def default_cache_dir() -> Path:
    """``$POVLEAF_CACHE``, else ``$XDG_CACHE_HOME/povleaf``, else ``~/.cache/povleaf`` (:func:`harness.tools.cache_dir`)."""
    return cache_dir()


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
        """The arrays stored under ``key``, or None if absent or not a sound entry."""
        path = self._path(key)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error):
            return None  # absent or unreadable: render again, then overwrite
        if str(arrays.pop(_KEY_FIELD, "")) != key:
            return None  # not written by put() for this key
        for value in arrays.values():
            if value.dtype.kind in "fc" and not np.isfinite(value).all():
                return None
        return arrays

    def put(self, key: str, arrays: dict[str, np.ndarray]) -> None:
        """Store ``arrays`` under ``key``, atomically."""
        if _KEY_FIELD in arrays:
            raise ValueError(f"array name {_KEY_FIELD!r} is reserved")
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{key}.", suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as stream:
                np.savez(stream, **arrays, **{_KEY_FIELD: np.array(key)})
                stream.flush()
                os.fsync(stream.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        _remove_stale_temporaries(path.parent)


def _remove_stale_temporaries(folder: Path) -> None:
    """Delete ``.*.tmp`` files left in ``folder`` by writers that were killed."""
    now = time.time()
    for tmp in folder.glob(".*.tmp"):
        try:
            if now - tmp.stat().st_mtime > STALE_TEMPORARY_S:
                tmp.unlink()
        except FileNotFoundError:
            pass
