"""Run the POV-Ray 3.7 binary: one scene, one EXR image, checked.

POV-Ray is a subprocess with a timeout; its console log is kept beside the image;
a non-zero exit, a missing or unreadable image, or an image of the wrong size is
an error, retried a bounded number of times.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .exr import read_exr_rgb

INSTALL_HINT = "install it with: apt-get install povray   (Debian/Ubuntu; POV-Ray 3.7 with OpenEXR output)"


class PovrayError(RuntimeError):
    """POV-Ray is missing, failed, or produced no usable image."""


@dataclass(frozen=True)
class RenderJob:
    """One render: a scene in a working directory that holds its generated includes."""

    scene: Path
    workdir: Path
    width: int
    height: int
    library_paths: tuple[Path, ...]
    threads: int = 1
    timeout_s: float = 600.0


def povray_binary() -> str:
    """Path of the POV-Ray executable (``$POVRAY`` or ``povray`` on PATH)."""
    name = os.environ.get("POVRAY", "povray")
    found = shutil.which(name)
    if found is None:
        raise PovrayError(f"POV-Ray executable {name!r} not found; {INSTALL_HINT}")
    return found


@functools.lru_cache(maxsize=None)
def povray_version(binary: str | None = None) -> str:
    """Version string that POV-Ray prints, e.g. '3.7.0.10.unofficial'."""
    binary = binary or povray_binary()
    done = subprocess.run([binary, "--version"], capture_output=True, text=True, timeout=60)
    match = re.search(r"POV-Ray\s+(\d+\.\d+\S*)", done.stdout + done.stderr)
    if match is None:
        raise PovrayError(f"could not read a POV-Ray version from {binary} --version")
    if not match.group(1).startswith("3.7"):
        raise PovrayError(f"POV-Ray 3.7 is required, found {match.group(1)}")
    return match.group(1)


def command_line(job: RenderJob, binary: str, output: Path) -> list[str]:
    """POV-Ray options: EXR output, no display, no antialiasing, fixed size and threads."""
    args = [
        binary,
        f"+I{job.scene}",
        f"+O{output}",
        "+FE",  # OpenEXR (half floats)
        f"+W{job.width}",
        f"+H{job.height}",
        "-D",  # no preview window
        "-A",  # no antialiasing: one ray per detector face
        "-P",  # no pause
        "-V",
        f"+WT{job.threads}",
    ]
    args += [f"+L{path}" for path in job.library_paths]
    return args


def render(job: RenderJob, attempts: int = 2) -> np.ndarray:
    """Render ``job`` and return its image, float64 array (height, width, 3).

    Retries up to ``attempts`` times on failure; the last failure raises
    :class:`PovrayError` with the tail of POV-Ray's log.
    """
    binary = povray_binary()
    output = job.workdir / (job.scene.stem + ".exr")
    log_path = job.workdir / (job.scene.stem + ".log")
    problem = ""
    for _ in range(attempts):
        output.unlink(missing_ok=True)
        try:
            done = subprocess.run(
                command_line(job, binary, output),
                cwd=job.workdir,
                capture_output=True,
                text=True,
                timeout=job.timeout_s,
                stdin=subprocess.DEVNULL,
            )
        except subprocess.TimeoutExpired:
            problem = f"POV-Ray timed out after {job.timeout_s} s"
            continue
        log_path.write_text(done.stdout + done.stderr)
        if done.returncode != 0:
            problem = f"POV-Ray exited with status {done.returncode}: {_tail(done.stderr)}"
            continue
        try:
            image = read_exr_rgb(output)
        except (OSError, RuntimeError, ValueError) as err:
            problem = f"POV-Ray wrote no readable image {output}: {err}"
            continue
        if image.shape[:2] != (job.height, job.width):
            problem = f"image {output} is {image.shape[:2]}, expected {(job.height, job.width)}"
            continue
        if not np.isfinite(image).all():
            problem = f"image {output} holds non-finite pixels"
            continue
        return image
    raise PovrayError(f"{problem} (scene {job.scene}, {attempts} attempt(s))")


def _tail(text: str, lines: int = 12) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])
