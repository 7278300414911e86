"""Long-lived POV-Ray processes: one process renders many jobs, one animation frame each.

A one-shot POV-Ray 3.7 run costs about 0.7 s of wall time that is not the
render (its threads poll each other every 50 ms while it starts and stops).
POV-Ray in animation mode (``+KFI1 +KFF<n>``) parses its scene again for every
frame, so a process started once can render a sequence of jobs: the scene it
runs (``povleaf_server.pov``, written here) waits at the start of each frame
until this module has written that frame's include, which names the job's scene.

The frame protocol
------------------
1. The job's generated files (its working folder's regular files, e.g.
   ``batch.inc``) are copied into the server's spool folder (the process's
   working folder, where a relative ``#include`` finds them first, as it finds
   them in the job's working folder in a one-shot run), and
   ``povleaf_frame<k>.inc`` is written there (write, then rename).
2. The scene loops ``#while (!file_exists(frame include))`` on
   ``file_exists("povleaf_gate")``: the gate is a FIFO, and opening a FIFO for
   reading blocks until it has a writer, so a waiting process sleeps in the
   kernel and uses no CPU (measured: benchmarks/render_server.py).  The driver
   holds the gate open (``O_RDWR``, which never blocks) until the frame include
   has been read, when its first line writes ``povleaf_started<k>`` to the
   output folder.  (POV-Ray's front end and its parser each open a file that
   the scene tests, so a single rendezvous would let only one through; while
   the gate is held, every open passes, and a pass with no frame include just
   loops back to the gate.)
3. The frame include ``#include``\\ s the job's scene by its absolute path; the
   frame's image is complete when POV-Ray closes it (inotify ``IN_CLOSE_WRITE``).

What a frame must not differ in from a one-shot render: the scene's own
numbers (the same files, the same command-line options, the same
``+L`` library paths, searched after the working folder) and POV-Ray's state
(each frame is parsed from scratch; media sampling with ``jitter 0`` has no
random part, and method 1's sample positions repeat to the bit: checked on
real renders by tests/test_render_server.py).  What does differ --
``clock``, ``frame_number``, ``input_file_name`` and the other animation
values -- a scene could read, so a job whose scene (or a file it includes by
name, or a generated file) names one is not served (:func:`servable`) and
renders one-shot.  A job marked ``mesh_row`` (one image row from a
``mesh_camera`` of distribution 0: pixel k is face k whatever the width) may be
rendered wider and cropped, so that one process serves the varying widths of an
optimiser's batches; a wider render's first pixels are bit-identical
(tests/test_render_server.py).

Confinement: the process runs under the same Landlock launcher as a one-shot
render (:func:`harness.render.povray.confined_command`): it may read the
library paths (which must hold the scene's folder) and its spool folder, and
write only its output folder.

Failures: a frame that does not appear within the job's ``timeout_s`` kills
the process and raises :class:`harness.render.povray.PovrayError`; a process
that dies (crash, kill, a parse error, which ends POV-Ray's animation) fails
the frame it was rendering, and the next job starts a new process.  An idle
process is stopped after :data:`IDLE_EXIT_S` and started again on demand; a
process also dies with the thread that started it (``PR_SET_PDEATHSIG``), so a
killed harness leaves none behind.

Where renders go: :func:`harness.render.povray.render` sends a job to this
process's shared pool (:func:`default_pool`) unless ``$POVLEAF_RENDER_SERVER``
is ``off`` (default ``on``), the job cannot be served (:func:`servable`: it then
renders one-shot), or :func:`serving` names another pool or :data:`ONE_SHOT`
for the calling context (``InProcessBackend(serve=...)`` does that for its
tasks).  Cache keys do not change: they never depended on how a render ran.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import os
import re
import select
import shutil
import signal
import struct
import subprocess
import tempfile
import threading
import time
import warnings
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from harness.render import povray
from harness.render.povray import PovrayError, RenderJob

__all__ = [
    "ANIMATION_NAMES",
    "FRAMES_PER_PROCESS",
    "IDLE_EXIT_S",
    "MAX_SERVERS",
    "MIN_ROW_WIDTH",
    "ONE_SHOT",
    "RenderServer",
    "SERVERS_PER_KEY",
    "SERVER_ENV",
    "ServerKey",
    "ServerPool",
    "default_pool",
    "default_route",
    "server_enabled",
    "server_key",
    "servable",
    "serving",
]

#: Frames one process renders before it ends and the next job starts a new one
#: (``+KFF``); its image names carry this many digits.
FRAMES_PER_PROCESS = 100_000
#: Processes of one :class:`ServerKey` a pool keeps: a process needs about 0.15 s after a frame
#: before it takes the next, so a second one takes back-to-back jobs meanwhile.
SERVERS_PER_KEY = 8
#: Processes a pool keeps in all (more only while more jobs run at once): images of many
#: sizes (transport renders of varying ray counts) replace the process idle longest.
MAX_SERVERS = 16
#: An idle process is stopped after this many seconds without a job.
IDLE_EXIT_S = 60.0
#: Narrowest image a ``mesh_row`` job is widened to (wider ones to the next power of two):
#: every batch render of ``harness.render.forward`` (at most 4,004 pixels) shares one kind of
#: process.  Pixels without a face cost nothing measurable: a 12-pixel job took 0.077 s
#: served 64 wide and 0.080 s 4,096 or 16,384 wide (benchmarks/render_server.py's small job).
MIN_ROW_WIDTH = 4096
SERVER_ENV = "POVLEAF_RENDER_SERVER"
#: SDL names whose value in a served frame differs from a one-shot render's.
ANIMATION_NAMES = ("clock", "clock_delta", "clock_on", "final_clock", "final_frame", "frame_number",
                   "initial_clock", "initial_frame", "input_file_name")
#: ... and those that differ when a ``mesh_row`` job is widened.
_WIDTH_NAMES = ("image_width",)
_PREFIX = "povleaf_"
_ROOT_PREFIX = "povleaf-server-"
#: A server folder whose harness is gone is deleted once this old, s (in case /tmp is shared
#: with another pid namespace, where that pid may be alive).
_ORPHAN_AGE_S = 3600.0
_GATE = _PREFIX + "gate"
_SCENE = _PREFIX + "server.pov"
_IN_CLOSE_WRITE = 0x00000008
#: A process's log is emptied at the start of a frame once it is this long, bytes (about 2 kB a frame).
_LOG_LIMIT = 1 << 20
_PR_SET_PDEATHSIG = 1
#: A path that enters a POV-Ray string: no quote, backslash (an escape) or control character.
_PLAIN_PATH = re.compile(r'^[^"\\\x00-\x1f\x7f]+$')
_INCLUDE = re.compile(r'#\s*include\s+"([^"]+)"')
_COMMENTS = re.compile(rb"//[^\n]*|/\*.*?\*/", re.S)
#: bytes.translate table: letters and '_' kept, every other byte a space.
_LETTERS = bytes(c if chr(c).isascii() and (chr(c).isalpha() or chr(c) == "_") else 32 for c in range(256))

_SERVER_SCENE = f"""// {_SCENE} -- written by harness.render.server: each animation frame renders one job.
#version 3.7;
#declare PovleafFrame = concat("{_PREFIX}frame", str(frame_number, 0, 0), ".inc");  // this frame's job
#while (!file_exists(PovleafFrame))
  #declare PovleafGate = file_exists("{_GATE}");  // a FIFO: blocks until the driver holds it open
#end
#include PovleafFrame
"""


def server_enabled() -> bool:
    """Whether in-process backends render through a pool (``$POVLEAF_RENDER_SERVER``, default on)."""
    value = os.environ.get(SERVER_ENV, "on").strip().lower() or "on"
    if value not in ("on", "off"):
        raise PovrayError(f"${SERVER_ENV} must be 'on' or 'off', got {value!r}")
    return value == "on" and _kernel_support()


@dataclass(frozen=True)
class ServerKey:
    """What a process is started with: jobs that share it share a process."""

    binary: str
    width: int
    height: int
    threads: int
    library_paths: tuple[Path, ...]


def server_key(job: RenderJob, binary: str) -> ServerKey:
    """The process a job renders in: its options, its width rounded up to a power of two if ``mesh_row``."""
    width = job.width
    if job.mesh_row and job.height == 1:
        width = max(MIN_ROW_WIDTH, 1 << (job.width - 1).bit_length())
    return ServerKey(os.path.realpath(binary), width, job.height, job.threads,
                     tuple(Path(p).resolve() for p in job.library_paths))


def servable(job: RenderJob) -> str | None:
    """Why ``job`` cannot render in a server (None if it can).

    A served frame sees the animation values of its process, and a relative
    include finds the spool folder before the library paths, so the scene must
    lie in a library path, name no animation value, open no file with ``#fopen``
    (a served process writes only its output folder, and reads the job's files
    only as copies, by relative name), and every path entering the frame include
    must be a plain POV-Ray string.  A script in POV-Ray's place
    (``$POVRAY``: a wrapper, or a test's stand-in) may expect a process per
    render, so it is only run one-shot.
    """
    binary = os.path.realpath(povray.povray_binary())
    if _is_script(binary):
        return f"{binary} is a script, not the POV-Ray program"
    scene = Path(job.scene).resolve()
    library = [Path(p).resolve() for p in job.library_paths]
    if scene.parent not in library:
        return f"the scene's folder {scene.parent} is not a library path"
    if not _PLAIN_PATH.match(str(scene)):
        return f"the scene path {scene} cannot enter a POV-Ray string"
    entries = list(Path(job.workdir).iterdir())
    if not all(p.is_file() for p in entries):
        return f"{job.workdir} holds more than files (only its files are copied for a frame)"
    files = _job_files(Path(job.workdir))
    if any(p.name.startswith(_PREFIX) for p in files):
        return f"a file of {job.workdir} starts with {_PREFIX!r}"
    names = set(ANIMATION_NAMES + (_WIDTH_NAMES if job.mesh_row else ()))
    workdir = os.fsencode(Path(job.workdir).resolve())
    for path in [*_included(scene, Path(job.workdir), tuple(library)), *files]:
        words = _words(path)
        used = sorted(words & names)
        if used:
            return f"{path} uses {', '.join(used)}, which a served frame sets differently"
        if "fopen" in words:
            return f"{path} opens files (#fopen): a served frame may write only its own output folder"
        if path in files and workdir in path.read_bytes():
            return f"{path} names the working folder, which a served frame cannot read"
    return None


def _job_files(workdir: Path) -> list[Path]:
    """The files a frame needs from the job's working folder: all but a render's image and log."""
    return [p for p in workdir.iterdir() if p.is_file() and p.suffix not in (".exr", ".log")]


def _is_script(binary: str) -> bool:
    stat = os.stat(binary)
    return _starts_with_shebang(binary, stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=16)
def _starts_with_shebang(binary: str, mtime_ns: int, size: int) -> bool:
    with open(binary, "rb") as program:
        return program.read(2) == b"#!"


def _words(path: Path) -> frozenset[str]:
    """The identifiers ``path`` holds outside comments (cached by path, size and mtime)."""
    stat = path.stat()
    return _words_in(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=64)
def _words_in(path: str, mtime_ns: int, size: int) -> frozenset[str]:
    # digits separate words too: a name with digits may split into false matches (then the
    # job renders one-shot), never hide a true one; 1.3 ms for a 734 kB batch include
    text = _COMMENTS.sub(b" ", Path(path).read_bytes()).translate(_LETTERS)
    return frozenset(word.decode() for word in text.split())


def _included(scene: Path, workdir: Path, library: tuple[Path, ...]) -> list[Path]:
    """``scene`` and every file it includes by a literal name, found where POV-Ray looks
    (the working folder, then the library paths)."""
    found, todo = [], [scene]
    while todo:
        path = todo.pop()
        if path in found:
            continue
        found.append(path)
        for name in _INCLUDE.findall(_COMMENTS.sub(b" ", path.read_bytes()).decode(errors="replace")):
            places = [Path(name)] if os.path.isabs(name) else [workdir / name, *(d / name for d in library)]
            todo += [p.resolve() for p in places if p.is_file()][:1]
    return found


class RenderServer:
    """One POV-Ray process in animation mode; :meth:`render` renders one job as its next frame.

    Not thread-safe: one job at a time (a :class:`ServerPool` hands each job its own server).
    The process starts on the first job, and again on the next job after it died.
    """

    def __init__(self, key: ServerKey):
        self.key = key
        self.root = Path(tempfile.mkdtemp(prefix=f"{_ROOT_PREFIX}{os.getpid()}-"))
        if not _PLAIN_PATH.match(str(self.root)):
            shutil.rmtree(self.root, ignore_errors=True)
            raise PovrayError(f"temporary folder {self.root} cannot enter a POV-Ray string (set TMPDIR)")
        self.spool = self.root / "spool"
        self.output = self.root / "out"
        self.spool.mkdir()
        self.output.mkdir()
        (self.spool / _SCENE).write_text(_SERVER_SCENE)
        os.mkfifo(self.spool / _GATE, 0o600)
        self.log_path = self.root / "povray.log"
        self.starts = 0  # processes started
        self.frames = 0  # frames rendered, over all processes
        self.last_used = time.monotonic()
        self._process: subprocess.Popen | None = None
        self._pidfd = -1
        self._frame = 0
        self._staged: list[Path] = []
        self._watch = _Watch(self.output)

    def __repr__(self) -> str:
        return f"RenderServer({self.key.width}x{self.key.height}, pid={self.pid}, frames={self.frames})"

    @property
    def pid(self) -> int | None:
        """Process id of the POV-Ray process, None when none runs."""
        return self._process.pid if self.alive else None

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def ready(self) -> bool:
        """Whether the process waits at its gate, so that a job starts at once (a FIFO opened
        for writing without blocking fails with ENXIO while it has no reader)."""
        if not self.alive:
            return False
        try:
            os.close(os.open(self.spool / _GATE, os.O_WRONLY | os.O_NONBLOCK | os.O_CLOEXEC))
        except OSError:
            return False
        return True  # the process looks for its frame include, finds none, and waits again

    def render(self, job: RenderJob) -> np.ndarray:
        """The image of ``job`` (float64, height x width x 3), bit for bit what a one-shot render gives.

        Raises :class:`PovrayError` when POV-Ray dies or fails the frame (the next
        call starts a new process) or the frame takes longer than ``job.timeout_s``
        (the process is killed).
        """
        if server_key(job, self.key.binary) != self.key:
            raise ValueError(f"job {job.scene} ({job.width}x{job.height}) does not fit {self!r}")
        deadline = time.monotonic() + job.timeout_s
        if not self.alive or self._frame >= FRAMES_PER_PROCESS:
            self.start()
        self._frame += 1
        frame = self._frame
        output = self.output / f"frame{frame:0{len(str(FRAMES_PER_PROCESS))}d}.exr"
        self._watch.clear()  # nothing written before this frame's staging is this frame's
        if self.log_path.stat().st_size > _LOG_LIMIT:
            os.truncate(self.log_path, 0)  # POV-Ray appends (O_APPEND): it writes on from 0
        log_from = self.log_path.stat().st_size
        self._stage(job, frame)
        try:
            with povray.registered(self._process):
                gate = os.open(self.spool / _GATE, os.O_RDWR | os.O_CLOEXEC)  # never blocks on Linux
                try:
                    self._wait_for(f"{_PREFIX}started{frame}", deadline, job)
                finally:
                    os.close(gate)
                self._wait_for(output.name, deadline, job)
            image = povray.checked_image(output, job, width=self.key.width)
        except PovrayError:
            self._save_log(job, log_from)
            raise
        except BaseException:  # KeyboardInterrupt mid-frame: a half-done frame would confuse the next
            self._stop()
            raise
        finally:
            output.unlink(missing_ok=True)
            (self.output / f"{_PREFIX}started{frame}").unlink(missing_ok=True)
            (self.spool / f"{_PREFIX}frame{frame}.inc").unlink(missing_ok=True)
            self.last_used = time.monotonic()
        self._save_log(job, log_from)
        self.frames += 1
        return image[:, : job.width]

    def close(self) -> None:
        """Kill the process (if any) and remove the server's folders."""
        self._stop()
        self._watch.close()
        shutil.rmtree(self.root, ignore_errors=True)

    def start(self) -> None:
        """Start a new process (killing the old one, if any); it waits for a job at its gate."""
        self._stop()
        home = Path(tempfile.mkdtemp(prefix="home-", dir=self.root))
        job = RenderJob(scene=self.spool / _SCENE, workdir=self.output, width=self.key.width,
                        height=self.key.height, library_paths=self.key.library_paths, threads=self.key.threads)
        args, env = povray.confined_command(job, self.key.binary, self.output / "frame.exr", home)
        args += ["+KFI1", f"+KFF{FRAMES_PER_PROCESS}"]
        with self.log_path.open("ab") as log:
            self._process = _spawn(args, env, self.spool, log)
        self._pidfd = os.pidfd_open(self._process.pid)
        self._frame = 0
        self.starts += 1

    def _stop(self) -> None:
        if self._process is not None:
            try:
                os.killpg(self._process.pid, signal.SIGKILL)  # its group: a wrapper's children too
            except ProcessLookupError:
                pass
            self._process.wait()
            self._process = None
        if self._pidfd >= 0:
            os.close(self._pidfd)
            self._pidfd = -1

    def _stage(self, job: RenderJob, frame: int) -> None:
        """Copy the job's files into the spool folder and write the frame's include (write, rename)."""
        for path in self._staged:
            path.unlink(missing_ok=True)
        self._staged = []
        for path in _job_files(Path(job.workdir)):
            shutil.copyfile(path, self.spool / path.name)
            self._staged.append(self.spool / path.name)
        started = self.output / f"{_PREFIX}started{frame}"
        text = (f"// frame {frame}: written by harness.render.server\n"
                f'#fopen PovleafStarted "{started}" write  // tells the driver the frame include was read\n'
                "#fclose PovleafStarted\n"
                f'#include "{Path(job.scene).resolve()}"\n')
        final = self.spool / f"{_PREFIX}frame{frame}.inc"
        partial = self.spool / f".{final.name}.tmp"
        partial.write_text(text)
        os.replace(partial, final)

    def _wait_for(self, name: str, deadline: float, job: RenderJob) -> None:
        """Until the process closes the file ``name`` in the output folder; raise if it dies or time runs out."""
        while not self._watch.seen(name):
            left = deadline - time.monotonic()
            if left <= 0:
                self._stop()
                raise PovrayError(f"POV-Ray render server: frame {self._frame} ({job.scene}) did not appear "
                                  f"within {job.timeout_s} s; the process was killed")
            ready, _, _ = select.select([self._watch.fd, self._pidfd], [], [], left)
            if self._watch.fd in ready:
                self._watch.read()
            elif self._pidfd in ready and not self._watch.read():
                status = self._process.wait()
                self._stop()
                problem = povray._exit_problem(status, self.log_path.read_text(errors="replace"))
                raise PovrayError(f"POV-Ray render server, frame {self._frame} ({job.scene}): {problem}"
                                  + (" (not retried)" if _cancelled(status, self.log_path) else ""))

    def _save_log(self, job: RenderJob, start: int) -> None:
        """The frame's part of the process's log, beside the job like a one-shot render's."""
        with self.log_path.open("rb") as log:
            log.seek(start)
            text = log.read().decode(errors="replace")
        (Path(job.workdir) / (Path(job.scene).stem + ".log")).write_text(
            f"=== render server {self.root.name}, process {self.starts}, frame {self._frame}\n{text}")


def _cancelled(status: int, log_path: Path) -> bool:
    return povray._cancelled(subprocess.CompletedProcess([], status, log_path.read_text(errors="replace"), ""))


class ServerPool:
    """Render servers by :class:`ServerKey`: a job takes an idle one, or a new one.

    :meth:`render` has :func:`harness.render.povray.render`'s contract (attempts,
    errors); a job that :func:`servable` refuses renders one-shot.  It keeps up to
    ``per_key`` processes of a key (spares, started when a job finds none at its
    gate) and ``max_servers`` in all; servers idle for ``idle_s`` are closed by a
    timer thread; :meth:`close` closes all.
    """

    def __init__(self, idle_s: float = IDLE_EXIT_S, per_key: int = SERVERS_PER_KEY,
                 max_servers: int = MAX_SERVERS):
        self.idle_s = float(idle_s)
        self.per_key = max(1, int(per_key))
        self.max_servers = max(1, int(max_servers))
        self._idle: dict[ServerKey, list[RenderServer]] = {}
        self._all: set[RenderServer] = set()
        self._lock = threading.Lock()
        self._closed = False
        self._reaper: threading.Timer | None = None
        _POOLS.add(self)

    def __enter__(self) -> "ServerPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"ServerPool({len(self._all)} server(s))"

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def servers(self) -> list[RenderServer]:
        with self._lock:
            return list(self._all)

    def render(self, job: RenderJob, attempts: int = 2) -> np.ndarray:
        """``job``'s image from a server (one-shot if the job cannot be served)."""
        if attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {attempts}")
        if servable(job) is not None:
            return povray.render_one_shot(job, attempts)
        key = server_key(job, povray.povray_binary())
        problem = None
        # the last of two or more attempts runs one-shot: a served process that crashed (POV-Ray 3.7
        # once aborted on its message queue's sanity check, vfepovms.cpp, under load 16) or a fault of
        # the server itself then costs one render, not the run
        for attempt in range(1, max(attempts - 1, 1) + 1):
            try:
                server = self._take(key)
            except OSError as err:  # no FIFO or inotify here: the job still renders
                warnings.warn(f"POV-Ray render server unavailable ({err}); rendering one-shot", RuntimeWarning,
                              stacklevel=2)
                return povray.render_one_shot(job, attempts)
            try:
                return server.render(job)
            except OSError as err:  # staging the job's files: the frame never started
                problem = PovrayError(f"POV-Ray render server could not stage {job.scene}: {err}")
            except PovrayError as err:
                problem = err
                if "(not retried)" in str(err):
                    raise
            finally:
                self._give_back(server)
        if attempts > 1:
            try:
                return povray.render_one_shot(job, 1)
            except PovrayError as err:
                raise PovrayError(f"served: {problem}; then one-shot: {err} ({attempts} attempt(s))") from err
        raise PovrayError(f"{problem} ({attempts} attempt(s))") from problem

    def close(self) -> None:
        """Close every server; the pool can no longer render."""
        with self._lock:
            self._closed = True
            servers, self._all, self._idle = list(self._all), set(), {}
            if self._reaper is not None:
                self._reaper.cancel()
        for server in servers:
            server.close()

    def _take(self, key: ServerKey) -> RenderServer:
        with self._lock:
            if self._closed:
                raise PovrayError("the render server pool is closed")
            idle = self._idle.setdefault(key, [])
            ready = [s for s in idle if s.ready()]
            if ready:
                idle.remove(ready[-1])
                return ready[-1]
            if not idle:  # all of this key busy: one more, in place of another key's idle one
                self._evict()
                server = RenderServer(key)
                self._all.add(server)
                return server
            # none at its gate yet: the one idle longest is the nearest to it, and a spare
            # started now will be there for a later job
            server = min(idle, key=lambda s: s.last_used)
            idle.remove(server)
            if sum(s.key == key for s in self._all) < self.per_key and len(self._all) < self.max_servers:
                spare = RenderServer(key)
                spare.start()
                self._all.add(spare)
                idle.append(spare)
            return server

    def _evict(self) -> None:
        """With ``max_servers`` processes, close the one idle longest (none while all are busy)."""
        idle = [s for servers in self._idle.values() for s in servers]
        if len(self._all) >= self.max_servers and idle:
            oldest = min(idle, key=lambda s: s.last_used)
            self._idle[oldest.key].remove(oldest)
            self._all.discard(oldest)
            oldest.close()

    def _give_back(self, server: RenderServer) -> None:
        with self._lock:
            if self._closed:
                closing = True
            else:
                closing = False
                self._idle.setdefault(server.key, []).append(server)
                if self._reaper is None:
                    self._schedule()
        if closing:
            server.close()

    def _schedule(self) -> None:
        self._reaper = threading.Timer(self.idle_s / 2, self._reap)
        self._reaper.daemon = True
        self._reaper.start()

    def _reap(self) -> None:
        """Close the servers idle for longer than ``idle_s``; run again while any stays."""
        now = time.monotonic()
        with self._lock:
            self._reaper = None
            if self._closed:
                return
            stale = [s for idle in self._idle.values() for s in idle if now - s.last_used > self.idle_s]
            for server in stale:
                self._idle[server.key].remove(server)
                self._all.discard(server)
            if self._all:
                self._schedule()
        for server in stale:
            server.close()


#: Open pools, closed at interpreter exit (their processes die with the spawner thread anyway).
_POOLS: "weakref.WeakSet[ServerPool]" = weakref.WeakSet()
_DEFAULT: ServerPool | None = None
_DEFAULT_LOCK = threading.Lock()


@atexit.register
def _close_pools() -> None:
    for pool in list(_POOLS):
        pool.close()


def _forget_pools() -> None:
    """In a forked child: the parent's pools and processes are not this process's."""
    global _DEFAULT, _SPAWNER, _DEFAULT_LOCK, _SPAWNER_LOCK
    _POOLS.clear()
    _DEFAULT, _SPAWNER = None, None
    _DEFAULT_LOCK, _SPAWNER_LOCK = threading.Lock(), threading.Lock()


class _OneShot:
    """The route of a render that gets a POV-Ray process of its own."""

    def __repr__(self) -> str:
        return "ONE_SHOT"

    @staticmethod
    def render(job: RenderJob, attempts: int = 2) -> np.ndarray:
        return povray.render_one_shot(job, attempts)


#: Route of :func:`serving` for one-shot renders.
ONE_SHOT = _OneShot()


def default_pool() -> ServerPool:
    """This process's shared pool (its idle processes stop after :data:`IDLE_EXIT_S`)."""
    global _DEFAULT
    with _DEFAULT_LOCK:
        if _DEFAULT is None or _DEFAULT.closed:
            _remove_orphaned_folders()
            _DEFAULT = ServerPool()
        return _DEFAULT


def _remove_orphaned_folders() -> None:
    """Delete the folders of servers whose harness process was killed (its pid is in the name)."""
    for folder in Path(tempfile.gettempdir()).glob(f"{_ROOT_PREFIX}*-*"):
        pid = folder.name[len(_ROOT_PREFIX):].split("-")[0]
        try:
            log = folder / "povray.log"  # a live server's process writes it every frame
            stale = time.time() - (log if log.exists() else folder).stat().st_mtime > _ORPHAN_AGE_S
        except FileNotFoundError:
            continue
        if pid.isdigit() and not Path(f"/proc/{pid}").exists() and stale:
            shutil.rmtree(folder, ignore_errors=True)


def default_route() -> "ServerPool | _OneShot":
    """Where :func:`harness.render.povray.render` sends a job outside :func:`serving`: the shared
    pool, or one-shot where ``$POVLEAF_RENDER_SERVER`` is off or the kernel lacks what a server needs."""
    return default_pool() if server_enabled() else ONE_SHOT


@contextlib.contextmanager
def serving(route: "ServerPool | _OneShot | None" = None) -> Iterator["ServerPool | _OneShot"]:
    """Within the block, :func:`harness.render.povray.render` in this context sends jobs to ``route``:
    a :class:`ServerPool`, or :data:`ONE_SHOT`.  Without ``route``, a pool opened and closed with the block.
    """
    own = route is None
    route = ServerPool() if own else route
    token = povray.ROUTE.set(route)
    try:
        yield route
    finally:
        povray.ROUTE.reset(token)
        if own:
            route.close()


# --- processes and files ------------------------------------------------------------

_SPAWNER: ThreadPoolExecutor | None = None
_SPAWNER_LOCK = threading.Lock()


def _spawn(args: list[str], env: dict, cwd: Path, log) -> subprocess.Popen:
    """Start a server process from one long-lived thread: it dies with that thread
    (``PR_SET_PDEATHSIG`` follows the thread that forked, and a backend's worker threads come and go)."""
    global _SPAWNER
    with _SPAWNER_LOCK:
        if _SPAWNER is None:
            _SPAWNER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="povleaf-server-spawner")
    return _SPAWNER.submit(subprocess.Popen, args, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=log,
                           stderr=subprocess.STDOUT, preexec_fn=_child_setup).result()


def _child_setup() -> None:
    """In the child: die with the spawner thread.  (Its own process group: Ctrl-C reaches the
    harness, which cancels the frames running, :func:`harness.render.povray.cancel_running`.)"""
    os.setpgid(0, 0)  # (Popen's process_group is Python 3.11 and later)
    ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


class _Watch:
    """inotify ``IN_CLOSE_WRITE`` events of one folder: the names of files written and closed there."""

    def __init__(self, folder: Path):
        libc = ctypes.CDLL(None, use_errno=True)
        self.fd = libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
        if self.fd < 0 or libc.inotify_add_watch(self.fd, os.fsencode(folder), _IN_CLOSE_WRITE) < 0:
            raise PovrayError(f"inotify on {folder} failed: {os.strerror(ctypes.get_errno())}")
        self._names: set[str] = set()

    def read(self) -> bool:
        """Take the pending events; whether there were any."""
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return False
        offset = 0
        while offset < len(data):
            _, _, _, size = struct.unpack_from("iIII", data, offset)
            offset += 16
            self._names.add(data[offset : offset + size].rstrip(b"\0").decode(errors="replace"))
            offset += size
        return True

    def clear(self) -> None:
        """Forget the names reported so far."""
        self.read()
        self._names.clear()

    def seen(self, name: str) -> bool:
        """Whether ``name`` was closed after writing (each name is reported once)."""
        self.read()
        if name in self._names:
            self._names.discard(name)
            return True
        return False

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


@functools.lru_cache(maxsize=None)
def _kernel_support() -> bool:
    """Linux with inotify and pidfd_open (5.3 or newer)."""
    if not hasattr(os, "pidfd_open") or not hasattr(os, "mkfifo"):
        return False
    try:
        os.close(os.pidfd_open(os.getpid()))
        _Watch(Path(tempfile.gettempdir())).close()
    except (OSError, PovrayError):
        return False
    return True


os.register_at_fork(after_in_child=_forget_pools)
