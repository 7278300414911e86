"""What a test needs that a machine may lack (markers that skip, the ANGERS folder), and helpers tests share.

A test marked ``requires_povray``, ``requires_angers``, ``requires_bpy``,
``requires_landlock`` or ``requires_chromium`` (registered in pyproject.toml) is skipped where that is
missing, with the reason and how to get it.  Each is checked once, when the first
test that needs it runs, so a selection without such tests never checks.
``-m "not slow"`` leaves out the long renders and fits (the marker ``slow``).
"""

from __future__ import annotations

import functools
from pathlib import Path

import pytest


@functools.cache
def _povray_missing() -> str | None:
    from harness.render.povray import PovrayError, povray_binary

    try:
        povray_binary()
    except PovrayError as err:  # names the binary looked for and the install command
        return str(err)
    return None


def _angers_folder() -> Path:
    from harness.fit.reproduce import default_angers_dir

    return default_angers_dir()


@functools.cache
def _angers_missing() -> str | None:
    folder = _angers_folder()
    if (folder / "metadata.csvy").is_file():
        return None
    return f"ANGERS data not found at {folder} (set ANGERS_DIR to its folder)"


@functools.cache
def _bpy_missing() -> str | None:
    from harness.render.cycles import bpy_available

    available, reason = bpy_available()
    return None if available else reason


@functools.cache
def _landlock_missing() -> str | None:
    from harness.render.povray import landlock_abi

    # Only a kernel without Landlock skips; $POVLEAF_SANDBOX=off fails the confinement tests.
    return None if landlock_abi() >= 1 else "kernel offers no Landlock: POV-Ray runs unconfined"


def chromium_binary() -> str | None:
    """A headless-capable Chromium: ``$CHROMIUM``, else ``chromium`` or ``chromium-browser`` on PATH."""
    import os
    import shutil

    return os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


@functools.cache
def _chromium_missing() -> str | None:
    if chromium_binary() is None:
        return "no Chromium ($CHROMIUM, chromium or chromium-browser on PATH); install: sudo apt-get install chromium"
    return None


#: marker -> why its requirement is missing here (None: present)
REQUIREMENTS = {
    "requires_povray": _povray_missing,
    "requires_angers": _angers_missing,
    "requires_bpy": _bpy_missing,
    "requires_landlock": _landlock_missing,
    "requires_chromium": _chromium_missing,
}


@pytest.hookimpl(tryfirst=True)  # before any fixture of the test is set up
def pytest_runtest_setup(item):
    for name, missing in REQUIREMENTS.items():
        if item.get_closest_marker(name) is not None and (reason := missing()) is not None:
            pytest.skip(reason)


@pytest.fixture(scope="session")
def angers_dir() -> Path:
    """The ANGERS folder (``$ANGERS_DIR``, else ``../shared/data/angers``); skips where it is absent."""
    reason = _angers_missing()
    if reason is not None:
        pytest.skip(reason)
    return _angers_folder()


def spread_parameters(p, count: int, seed: int):
    """(count, n) parameters of the parameterisation ``p`` spread over its search box, g 0-0.8
    (HyperBlend's anisotropy 0.5-0.9): the inversion tests' targets are the renders of these."""
    import numpy as np
    from harness.model.hyperblend import HYPERBLEND

    rng = np.random.default_rng(seed)
    x = p.search_lower + (p.search_upper - p.search_lower) * rng.uniform(0.05, 0.95, (count, p.size))
    x[:, 2] = rng.uniform(0.5, 0.9, count) if p is HYPERBLEND else rng.uniform(0.0, 0.8, count)
    return x
