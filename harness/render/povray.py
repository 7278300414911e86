"""Run the POV-Ray 3.7 binary: one scene, one EXR image, checked.

POV-Ray is a subprocess with a timeout; its console log is kept beside the image;
a non-zero exit, a crash, a kill, a missing or unreadable image, or an image of
the wrong size or with non-finite pixels is an error, retried a bounded number of
times.  An interrupted render (SIGINT or SIGTERM to POV-Ray) is not retried.

File access
-----------
POV-Ray 3.7 has its own I/O restrictions (``povray.conf``: ``[File I/O Security]
restricted`` with ``[Permitted Paths]``), but on Unix they are never enforced:
a typo in the 3.7 configuration parser (``line != label`` where ``==`` was
meant, POV-Ray bug FS#326, github.com/POV-Ray/povray/issues/158) leaves the
setting unset whatever the file says, so ``#include``, ``#fopen``/``#read``,
``#write`` and image maps reach any path the user can.  The harness therefore
confines each POV-Ray process itself with Linux Landlock (kernel 5.13 or newer,
unprivileged): the process may read the scene's folder, the library paths
(``povscenes/``) and the run's working folder, write only the working folder, and
read and execute the system software it needs to start (:data:`SYSTEM_PATHS`),
and use ``/dev/null``; TCP is denied (Landlock ABI 4 and later), and so are
signals and abstract sockets beyond the process itself (ABI 6 and later).
Not blocked: reading and running what lies under :data:`SYSTEM_PATHS` (system
programs and libraries, nothing of the user's), and ``stat`` of any path.  It still gets a private
``$HOME`` holding a restrictive ``.povray/3.7/povray.conf`` with the same
permitted paths (honoured by a POV-Ray build with that bug fixed) and a
``povray.ini`` of its own through ``$POVINI`` (so a ``povray.ini`` in the
working folder is never read).

``$POVLEAF_SANDBOX`` chooses: ``auto`` (default: Landlock where the kernel has
it, otherwise run unconfined with a warning), ``require`` (refuse to render
without it) or ``off``.  :func:`sandbox_status` says which applies; the run
manifest records it.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import functools
import inspect
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.io.exr import read_exr_rgb

__all__ = [
    "INSTALL_HINT",
    "PovrayError",
    "ROUTE",
    "RenderJob",
    "SANDBOX_ENV",
    "SYSTEM_DEVICES",
    "SYSTEM_PATHS",
    "cancel_running",
    "command_line",
    "confined_command",
    "landlock_abi",
    "povray_binary",
    "povray_version",
    "checked_image",
    "registered",
    "render",
    "render_one_shot",
    "sandbox_status",
]

INSTALL_HINT = "install it with: apt-get install povray   (Debian/Ubuntu; POV-Ray 3.7 with OpenEXR output)"

#: Read (and execute) only: what POV-Ray, or a shell script standing in for it,
#: needs to start.  Nothing here is user data; the standard include library
#: (/usr/share/povray-3.7) is deliberately not listed.
SYSTEM_PATHS = (
    "/usr/bin", "/usr/lib", "/usr/lib64", "/usr/libexec", "/bin", "/lib", "/lib64",
    "/etc/ld.so.cache", "/etc/povray", "/sys/devices/system/cpu",
)
#: Read and write: devices a shell script standing in for POV-Ray may redirect to.
SYSTEM_DEVICES = ("/dev/null",)
SANDBOX_ENV = "POVLEAF_SANDBOX"
_SANDBOX_MODES = ("auto", "require", "off")
#: Landlock system calls (the same numbers on every architecture that has them).
_LANDLOCK_SYSCALLS = (444, 445, 446)  # create_ruleset, add_rule, restrict_self
#: Status POV-Ray 3.7 exits with when a render is cancelled (SIGINT, SIGTERM).
_CANCELLED_STATUS = 2
#: POV-Ray processes started by :func:`render` and still running (see :func:`cancel_running`).
_RUNNING: set[subprocess.Popen] = set()
_RUNNING_LOCK = threading.Lock()
#: Where :func:`render` sends a job in this context (set by :func:`harness.render.server.serving`):
#: a :class:`harness.render.server.ServerPool` or ``server.ONE_SHOT``; None: ``server.default_route()``.
ROUTE: contextvars.ContextVar = contextvars.ContextVar("povleaf_render_route", default=None)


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
    #: One image row from a ``mesh_camera`` of distribution 0 (pixel k is face k, whatever
    #: the width): a render server may render it wider and keep the first ``width`` pixels.
    mesh_row: bool = False


def povray_binary() -> str:
    """Path of the POV-Ray executable (``$POVRAY`` or ``povray`` on PATH)."""
    name = os.environ.get("POVRAY", "povray")
    found = shutil.which(name)
    if found is None:
        raise PovrayError(f"POV-Ray executable {name!r} not found; {INSTALL_HINT}")
    return found


def povray_version(binary: str | None = None) -> str:
    """Version string that POV-Ray prints, e.g. '3.7.0.10.unofficial'.

    Asked once per binary path: the version keys the render cache, so it must
    be that of the binary :func:`render` runs (``$POVRAY`` may change).
    """
    return _version_of(os.path.realpath(binary or povray_binary()))


@functools.lru_cache(maxsize=None)
def _version_of(binary: str, attempts: int = 3, backoff_s: float = 0.5, timeout_s: float = 60.0) -> str:
    """The version ``binary --version`` prints, asked up to ``attempts`` times.

    Under load ``povray --version`` has printed no version in 1 run of 4, so a
    failed attempt is retried after ``backoff_s`` s, doubled each time; the
    error names each attempt's exit status and the tail of what POV-Ray printed.
    A version other than 3.7 is refused at once (it will not change on a retry).
    """
    failures = []
    for attempt in range(1, attempts + 1):
        if attempt > 1:
            time.sleep(backoff_s * 2 ** (attempt - 2))
        try:
            done = subprocess.run([binary, "--version"], capture_output=True, text=True, errors="replace",
                                  stdin=subprocess.DEVNULL, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            failures.append(f"attempt {attempt}: no answer within {timeout_s:g} s")
            continue
        except OSError as err:  # not executable, wrong format: a retry may still help under load
            failures.append(f"attempt {attempt}: could not start it: {err}")
            continue
        match = re.search(r"POV-Ray\s+(\d+\.\d+\S*)", done.stdout + done.stderr)
        if match is not None:
            if not match.group(1).startswith("3.7"):
                raise PovrayError(f"POV-Ray 3.7 is required, found {match.group(1)}")
            return match.group(1)
        failures.append(f"attempt {attempt}: exit status {done.returncode}; stdout: {_tail(done.stdout, 5)!r}; "
                        f"stderr: {_tail(done.stderr, 5)!r}")
    raise PovrayError(f"could not read a POV-Ray version from {binary} --version ({attempts} attempts): "
                      + " | ".join(failures))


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

    Tries up to ``attempts`` times; the last failure raises :class:`PovrayError`
    with the tail of POV-Ray's log.  A cancelled render raises at once.  The job
    goes to a long-lived POV-Ray process (:mod:`harness.render.server`, the same
    pixels) unless ``$POVLEAF_RENDER_SERVER`` is off, the job cannot be served
    (:func:`harness.render.server.servable`) or :func:`harness.render.server.serving`
    says otherwise; then to :func:`render_one_shot`.
    """
    route = ROUTE.get()
    if route is None:
        from harness.render import server  # imports this module

        route = server.default_route()
    return route.render(job, attempts)


def render_one_shot(job: RenderJob, attempts: int = 2) -> np.ndarray:
    """:func:`render` in a POV-Ray process of its own."""
    if attempts < 1:
        raise ValueError(f"attempts must be >= 1, got {attempts}")
    binary = povray_binary()
    output = job.workdir / (job.scene.stem + ".exr")
    log_path = job.workdir / (job.scene.stem + ".log")
    problem = ""
    for attempt in range(1, attempts + 1):
        output.unlink(missing_ok=True)
        with tempfile.TemporaryDirectory(prefix="povleaf-home-") as home:
            args, env = confined_command(job, binary, output, Path(home))
            try:
                done = _run(args, env, job)
            except subprocess.TimeoutExpired:
                problem = f"POV-Ray timed out after {job.timeout_s} s"
                with log_path.open("w" if attempt == 1 else "a") as log:
                    log.write(f"=== attempt {attempt} of {attempts}: {problem}\n")
                continue
        with log_path.open("w" if attempt == 1 else "a") as log:
            log.write(f"=== attempt {attempt} of {attempts}: exit status {done.returncode}\n")
            log.write(done.stdout + done.stderr)
        if done.returncode != 0:
            problem = _exit_problem(done.returncode, done.stderr)
            if _cancelled(done):
                raise PovrayError(f"{problem} (scene {job.scene}; not retried)")
            continue
        try:
            return checked_image(output, job)
        except PovrayError as err:
            problem = str(err)
    raise PovrayError(f"{problem} (scene {job.scene}, {attempts} attempt(s); log {log_path})")


def checked_image(output: Path, job: RenderJob, width: int | None = None) -> np.ndarray:
    """The image POV-Ray wrote for ``job`` (``width`` wide, default ``job.width``), or PovrayError."""
    try:
        image = read_exr_rgb(output)
    except (OSError, RuntimeError, ValueError) as err:
        raise PovrayError(f"POV-Ray wrote no readable image {output}: {err}") from err
    expected = (job.height, width or job.width)
    if image.shape[:2] != expected:
        raise PovrayError(f"image {output} is {image.shape[:2]}, expected {expected}")
    if not np.isfinite(image).all():
        raise PovrayError(f"image {output} holds non-finite pixels")
    return image


@contextlib.contextmanager
def registered(process: subprocess.Popen):
    """Within the block, :func:`cancel_running` also signals ``process``."""
    with _RUNNING_LOCK:
        _RUNNING.add(process)
    try:
        yield process
    finally:
        with _RUNNING_LOCK:
            _RUNNING.discard(process)


def _default_interrupt() -> None:
    """In the child: Ctrl-C stops POV-Ray even when this process was started with SIGINT
    ignored (a background job of a non-interactive shell), so a cancel is a cancel."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run(args: list[str], env: dict, job: RenderJob) -> subprocess.CompletedProcess:
    """Run POV-Ray to completion (or kill it at the timeout), known to :func:`cancel_running` meanwhile."""
    with subprocess.Popen(args, cwd=job.workdir, env=env, stdin=subprocess.DEVNULL,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, errors="replace",
                          preexec_fn=_default_interrupt) as process:
        with registered(process):
            try:
                stdout, stderr = process.communicate(timeout=job.timeout_s)
            except BaseException:
                process.kill()
                process.wait()
                raise
    return subprocess.CompletedProcess(args, process.returncode, stdout, stderr)


def cancel_running(sig: int = signal.SIGTERM) -> int:
    """Send ``sig`` to every POV-Ray process :func:`render` started that still runs; how many.

    For an interrupted caller (KeyboardInterrupt in the main thread while worker
    threads render): SIGTERM makes POV-Ray cancel its render and exit with
    status 2, so each :func:`render` raises at once, not retried, and nothing is cached.
    """
    with _RUNNING_LOCK:
        running = [p for p in _RUNNING if p.poll() is None]
    for process in running:
        try:
            process.send_signal(sig)
        except ProcessLookupError:
            pass
    return len(running)


def _exit_problem(status: int, stderr: str) -> str:
    if status < 0:
        try:
            name = signal.Signals(-status).name
        except ValueError:
            name = f"signal {-status}"
        verb = "crashed" if -status in (signal.SIGSEGV, signal.SIGBUS, signal.SIGABRT, signal.SIGFPE,
                                        signal.SIGILL) else "was killed"
        return f"POV-Ray {verb} ({name}): {_tail(stderr)}"
    return f"POV-Ray exited with status {status}: {_tail(stderr)}"


def _cancelled(done: subprocess.CompletedProcess) -> bool:
    """POV-Ray stopped because it was asked to (SIGINT/SIGTERM), not because it failed."""
    if done.returncode in (-signal.SIGINT, -signal.SIGTERM):
        return True
    return done.returncode == _CANCELLED_STATUS and "Render cancelled by user" in done.stdout + done.stderr


def _tail(text: str, lines: int = 12) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


# --- confinement ---------------------------------------------------------------------


def confined_command(job: RenderJob, binary: str, output: Path, home: Path) -> tuple[list[str], dict]:
    """Command line and environment that run ``job`` with file access confined.

    Writes the private ``home`` (povray.conf, povray.ini).  Readable: the scene's
    folder, the library paths and the working folder; writable: the working
    folder only.
    """
    workdir = Path(job.workdir).resolve()
    readable = _unique([Path(job.scene).resolve().parent, *(Path(p).resolve() for p in job.library_paths)])
    ini = _write_private_home(home, readable, workdir)
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(home), "POVINI": str(ini),
           "LC_ALL": "C", "TZ": "UTC0"}
    if "LD_LIBRARY_PATH" in os.environ:
        env["LD_LIBRARY_PATH"] = os.environ["LD_LIBRARY_PATH"]
    args = command_line(job, binary, output)
    status = sandbox_status()
    if status["mechanism"] != "landlock":
        return args, env
    spec = {
        "abi": status["abi"],
        "syscalls": _LANDLOCK_SYSCALLS,
        "system": [p for p in SYSTEM_PATHS if os.path.exists(p)],
        "read": [str(p) for p in [*readable, Path(home).resolve()] if p.exists()],
        "write": [str(workdir)],
        "devices": [p for p in SYSTEM_DEVICES if os.path.exists(p)],
        "program": os.path.realpath(binary),
    }
    return [sys.executable, "-I", "-S", "-c", _launcher_source(), json.dumps(spec), *args], env


def _write_private_home(home: Path, readable: list[Path], workdir: Path) -> Path:
    """``home/.povray/3.7/povray.conf`` (restricted) and ``home/povray.ini``; returns the ini."""
    conf_dir = home / ".povray" / "3.7"
    conf_dir.mkdir(parents=True)
    # POV-Ray's conf syntax has no escape: ';' starts a comment anywhere and a quote
    # ends the path, so a folder whose name holds one is left out (stricter, never looser).
    usable = lambda p: not set(str(p)) & set(';"\n\r')  # noqa: E731
    lines = ["; written by harness.render.povray for one render", "[File I/O Security]", "restricted",
             "[Shellout Security]", "forbidden", "[Permitted Paths]"]
    lines += [f'read* = "{p}"' for p in readable if usable(p)]
    lines += [f'read+write* = "{workdir}"'] if usable(workdir) else []
    (conf_dir / "povray.conf").write_text("\n".join(lines) + "\n")
    ini = home / "povray.ini"
    # What the harness relies on from Debian's system povray.ini; the command line sets the rest.
    ini.write_text("; written by harness.render.povray\nBounding_Threshold=3\nOutput_to_File=true\n")
    return ini


def _unique(paths: list[Path]) -> list[Path]:
    return list(dict.fromkeys(paths))


@functools.lru_cache(maxsize=None)
def landlock_abi() -> int:
    """Landlock ABI version the kernel offers; 0 where it has none."""
    if not sys.platform.startswith("linux"):
        return 0
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.syscall.restype = ctypes.c_long
        version = libc.syscall(_LANDLOCK_SYSCALLS[0], None, ctypes.c_size_t(0), ctypes.c_uint32(1))
    except (OSError, AttributeError):
        return 0
    return max(int(version), 0)


def sandbox_status() -> dict:
    """How POV-Ray's file access is confined: mechanism, ABI, the paths, or why not."""
    mode = os.environ.get(SANDBOX_ENV, "auto").strip().lower() or "auto"
    if mode not in _SANDBOX_MODES:
        raise PovrayError(f"${SANDBOX_ENV} must be one of {_SANDBOX_MODES}, got {mode!r}")
    readable = "the scene's folder, the library paths (povscenes/) and the run's working folder"
    if mode == "off":
        return {"mechanism": "none", "reason": f"${SANDBOX_ENV}=off"}
    abi = landlock_abi()
    if abi >= 1:
        return {
            "mechanism": "landlock",
            "abi": abi,
            "read": readable,
            "write": "the run's working folder",
            "system_read_execute": list(SYSTEM_PATHS),
            "devices_read_write": list(SYSTEM_DEVICES),
            "tcp": "denied" if abi >= 4 else "not restricted (Landlock ABI < 4)",
        }
    reason = "the kernel offers no Landlock (Linux >= 5.13 with landlock in its LSM list)"
    if mode == "require":
        raise PovrayError(f"POV-Ray cannot be confined: {reason}; set {SANDBOX_ENV}=auto to run it unconfined")
    _warn_unconfined(reason)
    return {"mechanism": "none", "reason": reason}


@functools.lru_cache(maxsize=None)
def _warn_unconfined(reason: str) -> None:
    warnings.warn(f"POV-Ray runs without file-access confinement: {reason}", RuntimeWarning, stacklevel=3)


@functools.lru_cache(maxsize=None)
def _launcher_source() -> str:
    return inspect.getsource(_landlock_exec) + "\n_landlock_exec()\n"


def _landlock_exec():  # pragma: no cover - runs in a fresh interpreter, see confined_command
    """Confine this process with Landlock, then exec POV-Ray (argv: spec JSON, program, args).

    Runs as ``python -I -S -c <this source>``, before POV-Ray starts, so that no
    thread of the harness is ever forked into it.  Standard library only.
    """
    import ctypes
    import json
    import os
    import stat
    import sys

    spec = json.loads(sys.argv[1])
    argv = sys.argv[2:]

    def fail(what):
        err = ctypes.get_errno()
        sys.stderr.write(f"povleaf sandbox: {what} failed: {os.strerror(err)}\n")
        sys.exit(125)

    abi = spec["abi"]
    create, add_rule, restrict = spec["syscalls"]
    libc = ctypes.CDLL(None, use_errno=True)
    libc.syscall.restype = ctypes.c_long
    execute, write_file, read_file, read_dir = 1 << 0, 1 << 1, 1 << 2, 1 << 3
    handled = (1 << 13) - 1  # ABI 1: execute .. make_sym
    if abi >= 2:
        handled |= 1 << 13  # refer
    if abi >= 3:
        handled |= 1 << 14  # truncate
    if abi >= 5:
        handled |= 1 << 15  # ioctl_dev
    file_rights = execute | write_file | read_file | (1 << 14) | (1 << 15)
    make_dir, make_reg, remove_dir, remove_file = 1 << 7, 1 << 8, 1 << 4, 1 << 5
    read = read_file | read_dir
    write = read | write_file | make_dir | make_reg | remove_dir | remove_file | (1 << 13) | (1 << 14)

    class RulesetAttr(ctypes.Structure):
        _fields_ = [("fs", ctypes.c_uint64), ("net", ctypes.c_uint64), ("scoped", ctypes.c_uint64)]

    class PathBeneath(ctypes.Structure):
        _pack_ = 1
        _fields_ = [("allowed", ctypes.c_uint64), ("fd", ctypes.c_int32)]

    net = 0b11 if abi >= 4 else 0  # bind_tcp | connect_tcp, no rule allows any port
    scoped = 0b11 if abi >= 6 else 0  # abstract unix sockets, signals outside the domain
    size = 8 if abi < 4 else 16 if abi < 6 else 24
    attr = RulesetAttr(handled, net, scoped)
    ruleset = libc.syscall(create, ctypes.byref(attr), ctypes.c_size_t(size), ctypes.c_uint32(0))
    if ruleset < 0:
        fail("landlock_create_ruleset")

    def allow(path, rights):
        try:
            fd = os.open(path, os.O_PATH | os.O_CLOEXEC)
        except FileNotFoundError:
            return
        try:
            if not stat.S_ISDIR(os.fstat(fd).st_mode):
                rights &= file_rights
            rule = PathBeneath(rights & handled, fd)
            if libc.syscall(add_rule, ctypes.c_int(ruleset), ctypes.c_int(1), ctypes.byref(rule),
                            ctypes.c_uint32(0)) < 0:
                fail(f"landlock_add_rule({path})")
        finally:
            os.close(fd)

    for path in spec["system"]:
        allow(path, read | execute)
    for path in spec["read"]:
        allow(path, read)
    for path in spec["write"]:
        allow(path, write)
    for path in spec["devices"]:
        allow(path, read_file | write_file)
    allow(spec["program"], read_file | execute)
    if libc.prctl(38, 1, 0, 0, 0) != 0:  # PR_SET_NO_NEW_PRIVS
        fail("prctl(PR_SET_NO_NEW_PRIVS)")
    if libc.syscall(restrict, ctypes.c_int(ruleset), ctypes.c_uint32(0)) < 0:
        fail("landlock_restrict_self")
    os.close(ruleset)
    try:
        os.execv(argv[0], argv)
    except OSError as err:
        sys.stderr.write(f"povleaf sandbox: cannot run {argv[0]}: {err}\n")
        sys.exit(127)
