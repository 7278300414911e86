"""Faults: a failing POV-Ray, a damaged cache, interrupted and concurrent
runs, and what a scene may read and write.

Faults are injected by putting a shell script in POV-Ray's place ($POVRAY): the
only way to make the real binary crash, hang or write a bad image on demand.
The script counts its calls in a file, so retries are measured, not assumed.
The parse-error, timeout, missing-image, truncated-image and not-a-zip cache
basics are in tests/test_povray_faults.py.
"""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from harness.render import povray
from harness.render.cache import RenderCache
from harness.cli import main
from harness.render.forward import TILES_PER_RENDER, _chunks, forward
from harness.model.params import LeafParams
from harness.render.povray import PovrayError, RenderJob

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.requires_povray
try:
    REAL = povray.povray_binary()
except PovrayError:  # every test here is skipped then (requires_povray)
    REAL = "povray"

GOOD = "#version 3.7;\nglobal_settings { assumed_gamma 1 }\nbackground { rgb <0.25, 0.5, 1> }\ncamera { location -z look_at 0 }\n"
#: Shell: the +O argument's file in $f.
OUTPUT_FILE = 'for a in "$@"; do case "$a" in +O*) f="${a#+O}";; esac; done\n'
LEAVES = LeafParams(sigma_a=[1.0, 0.5, 0.2, 2.0], sigma_s=[2.0, 1.0, 0.1, 0.5], g=[0.0, 0.5, 0.0, -0.3])


def stand_in(folder: Path, monkeypatch, body: str, count: bool = True) -> Path:
    """Put a shell script in POV-Ray's place; with ``count`` it appends a line to
    ``folder/calls`` per call, so ``folder`` must be writable by it (the render's
    working folder, or anywhere once the sandbox is off).  ``$REAL`` in ``body``
    is the real binary.
    """
    script = folder / "povray-stand-in.sh"
    calls = folder / "calls"
    script.write_text(
        f'#!/bin/sh\nREAL="{REAL}"\n[ "$1" = --version ] && exec "$REAL" --version\n'
        + (f'echo "$$" >> "{calls}"\n' if count else "") + body
    )
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("POVRAY", str(script))
    return calls


def _calls(path: Path) -> int:
    return len(path.read_text().splitlines()) if path.exists() else 0


def _job(folder: Path, text: str = GOOD, **kw) -> RenderJob:
    scene = folder / "scene.pov"
    scene.write_text(text)
    return RenderJob(scene=scene, workdir=folder, width=2, height=1, library_paths=(), **kw)


# --- POV-Ray failing: bounded retries, then a clear error ---------------------------------

#: fault -> (stand-in script, what the error says)
RENDER_FAULTS = {
    "crash": ("kill -SEGV $$\n", r"POV-Ray crashed \(SIGSEGV\)"),
    "killed": ("kill -KILL $$\n", r"POV-Ray was killed \(SIGKILL\)"),
    "exit_status": ('echo "Fatal error: out of memory" >&2\nexit 3\n', r"exited with status 3: Fatal error: out of memory"),
    "zero_byte_image": ('"$REAL" "$@" || exit $?\n' + OUTPUT_FILE + ': > "$f"\n', r"no readable image"),
    "corrupt_image": (  # zeros over the last 64 bytes: the compressed pixels and the line offsets
        '"$REAL" "$@" || exit $?\n' + OUTPUT_FILE
        + 'printf "%064d" 0 | dd of="$f" bs=1 seek=$(( $(wc -c < "$f") - 64 )) conv=notrunc 2> /dev/null\n',
        r"no readable image",
    ),
    "wrong_size_image": ('exec "$REAL" "$@" +W3\n', r"is \(1, 3\), expected \(1, 2\)"),
}


@pytest.mark.parametrize("fault", RENDER_FAULTS)
def test_render_fault_is_retried_a_bounded_number_of_times(tmp_path, monkeypatch, fault):
    body, message = RENDER_FAULTS[fault]
    calls = stand_in(tmp_path, monkeypatch, body)
    with pytest.raises(PovrayError, match=message) as info:
        povray.render(_job(tmp_path), attempts=2)
    assert _calls(calls) == 2
    assert "2 attempt(s)" in str(info.value) and str(tmp_path / "scene.pov") in str(info.value)


#: Fails its first call, then is the real POV-Ray ({folder}: the run's folder).
TRANSIENT = '[ -e "{folder}/failed" ] || {{ : > "{folder}/failed"; exit 1; }}\nexec "$REAL" "$@"\n'


def test_transient_fault_is_retried_and_then_renders(tmp_path, monkeypatch):
    calls = stand_in(tmp_path, monkeypatch, TRANSIENT.format(folder=tmp_path))
    image = povray.render(_job(tmp_path), attempts=2)
    np.testing.assert_array_equal(image[0, 0], [0.25, 0.5, 1.0])
    assert _calls(calls) == 2


SLOW = GOOD + "box { -1, 1 pigment { rgbf 1 } hollow interior { media { scattering { 1, 1 } method 2 intervals 250 samples 200 } } }\nlight_source { <0, 9, -9> rgb 1 }\n"


INTERRUPTIONS = {
    "stand-in_interrupted": "kill -INT $$\n",
    # SIGTERM: a background job of a non-interactive shell ignores SIGINT
    "real_povray_cancelled": '"$REAL" "$@" & p=$!\nsleep 0.7\nkill -TERM $p\nwait $p\n',
}


def slow_job(folder: Path) -> RenderJob:
    """A render of a few seconds: a 60 x 60 image of a finely sampled media box."""
    return RenderJob(scene=_job(folder, SLOW).scene, workdir=folder, width=60, height=60, library_paths=())


@pytest.mark.parametrize("interruption", INTERRUPTIONS)
def test_interrupted_render_is_not_retried(tmp_path, monkeypatch, interruption):
    calls = stand_in(tmp_path, monkeypatch, INTERRUPTIONS[interruption])
    job = slow_job(tmp_path)
    with pytest.raises(PovrayError, match="not retried"):
        povray.render(job, attempts=3)
    assert _calls(calls) == 1


def cancel_a_render(folder: Path) -> dict:
    """Start a slow real render in a thread, then :func:`harness.render.povray.cancel_running`."""
    outcome = {}

    def target():
        try:
            povray.render(slow_job(folder), attempts=3)
            outcome["error"] = None
        except PovrayError as err:
            outcome["error"] = str(err)

    thread = threading.Thread(target=target)
    thread.start()
    while not povray._RUNNING and thread.is_alive():
        time.sleep(0.01)
    time.sleep(0.3)
    start = time.monotonic()
    outcome["signalled"] = povray.cancel_running()
    thread.join(timeout=60)
    outcome["stop_s"] = time.monotonic() - start
    return outcome


def test_cancel_running_stops_renders_at_once_without_retry(tmp_path):
    got = cancel_a_render(tmp_path)
    assert got["signalled"] == 1 and got["stop_s"] < 10
    assert got["error"] is not None and "not retried" in got["error"], got["error"]
    assert not povray._RUNNING


def test_missing_povray_fails_the_cli_with_the_install_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("POVRAY", "povray-that-is-not-installed")
    params = tmp_path / "leaves.csv"
    params.write_text("sigma_a,sigma_s,g\n1,2,0\n")
    results, cache = tmp_path / "results", tmp_path / "cache"
    assert main(["forward", str(params), "--results", str(results), "--cache", str(cache)]) == 2
    assert "not found; install it with: apt-get install povray" in capsys.readouterr().err
    assert not results.exists() and not list(cache.rglob("*.npz"))


# --- never a cached wrong value --------------------------------------------------------------


def _entries(cache_dir: Path) -> list[Path]:
    return sorted(cache_dir.rglob("*.npz"))


def test_failed_renders_leave_nothing_in_the_cache(tmp_path, monkeypatch):
    stand_in(tmp_path, monkeypatch, "exit 1\n", count=False)
    cache = tmp_path / "cache"
    with pytest.raises(PovrayError, match="exited with status 1"):
        forward(LEAVES, cache=RenderCache(cache), workers=2)
    assert not _entries(cache) and not list(cache.rglob("*.tmp"))


@pytest.mark.parametrize("colour", ["0", "0.5"])
def test_readable_but_wrongly_lit_image_is_refused_and_not_cached(tmp_path, monkeypatch, colour):
    # Renders a uniform image of the right size (another scene, written in the run's folder):
    # black, or grey whites that would otherwise pass as a calibration.
    black = GOOD.replace("<0.25, 0.5, 1>", colour)
    stand_in(tmp_path, monkeypatch, f"printf '%s' '{black}' > black.pov\nexec \"$REAL\" \"$@\" +Iblack.pov\n", count=False)
    cache = tmp_path / "cache"
    with pytest.raises(PovrayError, match="white references rendered .* expected 1.0"):
        forward(LEAVES, cache=RenderCache(cache), workers=1)
    assert not _entries(cache)


@pytest.fixture(scope="module")
def clean_leaves(tmp_path_factory):
    """LEAVES rendered by the real POV-Ray into an empty cache: (result, cache folder)."""
    folder = tmp_path_factory.mktemp("clean")
    result = forward(LEAVES, cache=RenderCache(folder), workers=2)
    return result, folder


def test_transient_failure_caches_the_right_value(tmp_path, monkeypatch, clean_leaves):
    monkeypatch.setenv(povray.SANDBOX_ENV, "off")  # the stand-in keeps its state outside the run's folder
    stand_in(tmp_path, monkeypatch, f'mkdir "{tmp_path}/failed" 2>/dev/null && exit 1\nexec "$REAL" "$@"\n')
    cache = tmp_path / "cache"
    result = forward(LEAVES, cache=RenderCache(cache), workers=2)
    np.testing.assert_array_equal(result.reflectance, clean_leaves[0].reflectance)
    np.testing.assert_array_equal(result.transmittance, clean_leaves[0].transmittance)
    for entry in _entries(cache):
        reference = RenderCache(clean_leaves[1]).get(entry.stem)
        stored = RenderCache(cache).get(entry.stem)
        assert reference is not None and stored is not None
        assert all(np.array_equal(stored[k], reference[k]) for k in reference)


def test_truncated_cache_entry_is_rendered_again(tmp_path, clean_leaves):
    cache = tmp_path / "cache"
    forward(LEAVES, cache=RenderCache(cache), workers=1)
    (entry,) = _entries(cache)
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
    again = forward(LEAVES, cache=RenderCache(cache), workers=1)
    assert [r.cached for r in again.renders] == [False]
    np.testing.assert_array_equal(again.reflectance, clean_leaves[0].reflectance)
    assert RenderCache(cache).get(entry.stem) is not None  # rewritten whole


def _corrupt(kind: str, path: Path, cache: RenderCache) -> None:
    data = path.read_bytes()
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "flipped_byte":  # inside the stored array: the zip member's CRC-32 catches it
        b = bytearray(data)
        b[data.index(b"\x93NUMPY", data.index(b"x.npy")) + 130] ^= 0x01
        path.write_bytes(bytes(b))
    elif kind == "other_key":  # a sound entry, stored under another key's name
        cache.put("0" * 64, {"x": np.arange(200.0) + 1})
        path.write_bytes(cache._path("0" * 64).read_bytes())
    elif kind == "pickle":
        with open(path, "wb") as f:
            np.savez(f, x=np.array([object()], dtype=object), __key__=np.array(path.stem))
    elif kind == "non_finite":
        with open(path, "wb") as f:
            np.savez(f, x=np.full(200, np.nan), __key__=np.array(path.stem))
    elif kind == "written_without_key":
        with open(path, "wb") as f:
            np.savez(f, x=np.arange(200.0))


DAMAGE = ["truncated", "empty", "flipped_byte", "other_key", "pickle", "non_finite", "written_without_key"]


@pytest.mark.parametrize("kind", DAMAGE)
def test_damaged_cache_entry_is_a_miss(tmp_path, kind):
    cache = RenderCache(tmp_path)
    key = "ab" + "1" * 62
    cache.put(key, {"x": np.arange(200.0)})
    np.testing.assert_array_equal(cache.get(key)["x"], np.arange(200.0))
    _corrupt(kind, cache._path(key), cache)
    assert cache.get(key) is None


def test_killed_writer_leaves_no_entry_and_its_temporary_is_cleaned(tmp_path):
    cache = RenderCache(tmp_path)
    key = "cd" + "2" * 62
    folder = tmp_path / key[:2]
    folder.mkdir()
    stale = folder / f".{key}.dead.tmp"  # what a writer killed mid-put leaves
    stale.write_bytes(b"PK\x03\x04partial")
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    assert cache.get(key) is None
    cache.put(key, {"x": np.zeros(3)})
    assert not stale.exists() and [p.name for p in folder.iterdir()] == [f"{key}.npz"]


# --- two processes on one cache ---------------------------------------------------------------

_HAMMER = """
import sys, numpy as np
from harness.render.cache import RenderCache
import os, time
role, root, key, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
cache = RenderCache(root)
if role == "reader":  # until the writers are done
    seen, bad = 0, 0
    deadline = time.monotonic() + 120
    while not os.path.exists(os.path.join(root, "stop")) and time.monotonic() < deadline:
        got = cache.get(key)
        if got is None:
            continue
        x = got["x"]
        seen += 1
        if x.shape != (300_000,) or not (x == x[0]).all() or x[0] not in (1.0, 2.0):
            bad += 1
    print(seen, bad)
else:
    for _ in range(n):
        cache.put(key, {"x": np.full(300_000, float(role))})
"""


def hammer(root: Path, puts: int = 30) -> dict:
    """Two writer processes put one key ``puts`` times each while a reader process gets it."""
    key = "ef" + "3" * 62
    root.mkdir(parents=True, exist_ok=True)
    RenderCache(root).put(key, {"x": np.full(300_000, 1.0)})
    cmd = [sys.executable, "-c", _HAMMER]
    reader = subprocess.Popen([*cmd, "reader", str(root), key, "0"], stdout=subprocess.PIPE, text=True)
    writers = [subprocess.Popen([*cmd, role, str(root), key, str(puts)]) for role in ("1", "2")]
    codes = [w.wait(timeout=120) for w in writers]
    (root / "stop").touch()
    seen, bad = map(int, reader.communicate(timeout=120)[0].split())
    final = RenderCache(root).get(key)
    return {"writer_exits": codes, "reader_exit": reader.returncode, "reads": seen, "bad_reads": bad,
            "final_value": None if final is None else float(final["x"][0]),
            "files": sorted(p.name for p in (root / key[:2]).iterdir())}


def test_concurrent_writers_and_a_reader_never_see_a_partial_or_mixed_entry(tmp_path):
    got = hammer(tmp_path)
    assert got["writer_exits"] == [0, 0] and got["reader_exit"] == 0
    assert got["bad_reads"] == 0 and got["reads"] > 0
    assert got["final_value"] in (1.0, 2.0) and got["files"] == ["ef" + "3" * 62 + ".npz"]


def cli(*args, env=None, **kw) -> subprocess.Popen:
    """``python -m harness ARGS`` as a subprocess of this checkout."""
    return subprocess.Popen(
        [sys.executable, "-m", "harness", *map(str, args)],
        cwd=REPO, env={**os.environ, **(env or {})}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # a run started from a background job inherits SIGINT ignored; a user's Ctrl-C is not
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kw,
    )


def forward_cli(params: Path, results: Path, cache: Path, **kw) -> subprocess.Popen:
    return cli("forward", params, "--workers", 3, "--run-id", "r", "--results", results, "--cache", cache, **kw)


def write_params_csv(path: Path) -> Path:
    """TILES_PER_RENDER + 1 leaves of distinct g: one per tile, so several renders (harness.render.forward._chunks)."""
    n = TILES_PER_RENDER + 1
    rows = [f"{0.1 + 0.3 * (i % 7):.2f},{0.05 + 0.4 * (i % 5):.2f},{-0.9 + 1.8 * i / (n - 1):.7f}" for i in range(n)]
    path.write_text("sigma_a,sigma_s,g\n" + "\n".join(rows) + "\n")
    return path


def reference_run(root: Path, params: Path) -> bytes:
    """rt.csv of one uninterrupted run from an empty cache."""
    done = forward_cli(params, root / "results", root / "c")
    _, err = done.communicate(timeout=300)
    assert done.returncode == 0, err
    return (root / "results" / "r" / "rt.csv").read_bytes()


@pytest.fixture(scope="module")
def params_csv(tmp_path_factory):
    return write_params_csv(tmp_path_factory.mktemp("params") / "leaves.csv")


@pytest.fixture(scope="module")
def reference_table(tmp_path_factory, params_csv):
    return reference_run(tmp_path_factory.mktemp("reference"), params_csv)


def two_runs_at_once(root: Path, params: Path) -> dict:
    runs = [forward_cli(params, root / f"results{i}", root / "c") for i in (1, 2)]
    errors = [run.communicate(timeout=300)[1] for run in runs]
    entries = _entries(root / "c")
    return {
        "exits": [run.returncode for run in runs],
        "errors": errors,
        "tables": [(root / f"results{i}" / "r" / "rt.csv").read_bytes() for i in (1, 2)],
        "entries": len(entries),
        "sound_entries": sum(RenderCache(root / "c").get(e.stem) is not None for e in entries),
        "temporaries": len(list((root / "c").rglob("*.tmp"))),
    }


@pytest.mark.slow
def test_two_runs_at_once_on_one_cache(tmp_path, params_csv, reference_table):
    got = two_runs_at_once(tmp_path, params_csv)
    assert got["exits"] == [0, 0], got["errors"]
    assert got["tables"] == [reference_table, reference_table]
    assert got["entries"] == got["sound_entries"] == len(_chunks(TILES_PER_RENDER + 1)) and got["temporaries"] == 0


# --- interrupted runs resume from the cache -------------------------------------------------------


def interrupt_and_resume(root: Path, params: Path, sig: int) -> dict:
    """Run forward with a POV-Ray whose first call renders and whose later call renders and
    then hangs; once the first render is cached, send ``sig`` to the run's whole process
    group (as Ctrl-C does; SIGKILL as a crash or an OOM kill); then run again, unhindered."""
    results, cache = root / "results", root / "c"
    root.mkdir(parents=True, exist_ok=True)
    script = root / "povray-slow.sh"
    script.write_text(f'#!/bin/sh\n[ "$1" = --version ] && exec "{REAL}" --version\n'
                      f'mkdir "{root}/first" 2>/dev/null && exec "{REAL}" "$@"\n"{REAL}" "$@"\nexec sleep 120\n')
    script.chmod(0o755)
    env = {"POVRAY": str(script), povray.SANDBOX_ENV: "off"}  # the script keeps its state outside the run folder
    run = forward_cli(params, results, cache, env=env, start_new_session=True)
    deadline = time.monotonic() + 60
    while not _entries(cache) and time.monotonic() < deadline and run.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)  # let the other render reach its hang
    sent = time.monotonic()
    os.killpg(run.pid, sig)
    _, err = run.communicate(timeout=60)
    got = {
        "exit": run.returncode,
        "exit_s": time.monotonic() - sent,
        "stderr_tail": err.strip().splitlines()[-1:] if err.strip() else [],
        "entries_after_kill": len(_entries(cache)),
        "temporaries_after_kill": len(list(cache.rglob("*.tmp"))),
        "results_after_kill": sorted(p.name for p in results.iterdir()) if results.exists() else [],
    }
    resumed = forward_cli(params, results, cache)
    _, err = resumed.communicate(timeout=300)
    got["resumed_exit"], got["resumed_stderr"] = resumed.returncode, err
    if resumed.returncode == 0:
        got["table"] = (results / "r" / "rt.csv").read_bytes()
        got["cached"] = sorted(r["cached"] for r in json.loads((results / "r" / "run.json").read_text())["renders"])
    return got


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_interrupted_run_resumes_to_the_same_table(tmp_path, params_csv, reference_table, sig):
    got = interrupt_and_resume(tmp_path, params_csv, sig)
    assert got["exit"] != 0
    assert got["entries_after_kill"] == 1 and got["temporaries_after_kill"] == 0
    assert got["results_after_kill"] == []
    assert got["resumed_exit"] == 0, got["resumed_stderr"]
    assert got["table"] == reference_table
    renders = len(_chunks(TILES_PER_RENDER + 1))
    assert got["cached"] == [False] * (renders - 1) + [True]  # the render done before the signal was not redone


# --- what a scene may read and write -----------------------------------------------------------


def _png(path: Path) -> Path:
    """A 2 x 1 red PNG, written by hand (no image library needed)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    header = struct.pack(">IIBBBBB", 2, 1, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\x00" + b"\xff\x00\x00" * 2)) + chunk(b"IEND", b""))
    return path


def make_places(root: Path) -> tuple[Path, Path, Path]:
    """A run folder, a library folder (like povscenes/) and a folder outside both."""
    run, library, outside = (root / name for name in ("run", "library", "outside"))
    for folder in (run, library, outside):
        folder.mkdir(parents=True)
    (library / "lib.inc").write_text("#declare FromLibrary = 0.5;\n")
    (outside / "secret.inc").write_text("#declare Secret = 1;\n")
    (outside / "log.txt").write_text("before\n")
    _png(outside / "red.png")
    _png(run / "red.png")
    return run, library, outside


@pytest.fixture
def places(tmp_path):
    return make_places(tmp_path)


def render_in(places, body: str) -> np.ndarray:
    """Render GOOD + ``body`` as a scene of the run folder, with the library folder on +L."""
    run, library, _ = places
    scene = run / "scene.pov"
    scene.write_text(GOOD + body)
    return povray.render(RenderJob(scene=scene, workdir=run, width=2, height=1, library_paths=(library,)), attempts=1)


#: scene text (with {outside}, {library}) -> what POV-Ray says when it is refused
OUTSIDE_ACCESS = {
    "include_outside": ('#include "{outside}/secret.inc"\n', "Cannot open include file"),
    "read_etc_passwd": ('#fopen F "/etc/passwd" read\n#read (F, S)\n', "Cannot open user file /etc/passwd (read)"),
    "write_outside": ('#fopen F "{outside}/new.txt" write\n#write (F, "x")\n#fclose F\n', "(write)"),
    "append_outside": ('#fopen F "{outside}/log.txt" append\n#write (F, "x")\n#fclose F\n', "(append)"),
    "write_library": ('#fopen F "{library}/new.inc" write\n#write (F, "x")\n#fclose F\n', "(write)"),
    "image_map_outside": ('plane {{ z, 1 pigment {{ image_map {{ png "{outside}/red.png" }} }} }}\n', "Cannot find image"),
    "include_repository": (f'#include "{REPO}/README.md"\n', "Cannot open include file"),
    "standard_include": ('#include "/usr/share/povray-3.7/include/colors.inc"\n', "Cannot open include file"),
}


_NEW_MESSAGE = re.compile(r"(File '|Fatal error|Render failed|Possible Parse|Parse Warning|===|---)")


def unwrap(text: str) -> str:
    """POV-Ray's console output with its line wrapping undone: it breaks a message before
    the space at a word boundary (the next line starts with that one space) or, within a
    word, at 79-80 columns; a new message starts a line."""
    out: list[str] = []
    for line in text.split("\n"):
        if out and (re.match(r" \S", line) or (len(out[-1]) >= 79 and not _NEW_MESSAGE.match(line))):
            out[-1] += line
        else:
            out.append(line)
    return "\n".join(out)


def outside_access(places, case: str) -> tuple[str | None, bool]:
    """Render OUTSIDE_ACCESS[case]: (POV-Ray's error with its line breaks undone, or None; files unchanged)."""
    _, library, outside = places
    before = sorted((p.name, p.read_bytes()) for p in [*outside.iterdir(), *library.iterdir()])
    try:
        render_in(places, OUTSIDE_ACCESS[case][0].format(outside=outside, library=library))
        error = None
    except PovrayError as err:
        error = unwrap(str(err))
    return error, sorted((p.name, p.read_bytes()) for p in [*outside.iterdir(), *library.iterdir()]) == before


@pytest.mark.requires_landlock
@pytest.mark.parametrize("case", OUTSIDE_ACCESS)
def test_scene_cannot_read_or_write_outside_its_folders(places, case):
    if case == "standard_include" and not Path("/usr/share/povray-3.7/include/colors.inc").exists():
        pytest.skip("no POV-Ray standard include library installed")
    error, unchanged = outside_access(places, case)
    assert error is not None and "Parse Error" in error and OUTSIDE_ACCESS[case][1] in error, error
    assert unchanged


def test_scene_reads_its_folders_and_writes_the_run_folder(places):
    run, library, _ = places
    body = (
        '#include "lib.inc"\n'  # from the library path
        '#fopen F "note.txt" write\n#write (F, FromLibrary, "\\n")\n#fclose F\n'
        '#fopen F "note.txt" read\n#read (F, Back)\n#fclose F\n'
        'plane { z, 1 pigment { image_map { png "red.png" } } finish { ambient Back * 2 diffuse 0 } }\n'
    )
    image = render_in(places, body)
    np.testing.assert_array_equal(image[0], [[1.0, 0.0, 0.0]] * 2)
    assert (run / "note.txt").read_text().startswith("0.5")


def expected_visibility(places) -> dict[str, int]:
    """Path -> 1 where a confined scene can open it, 0 where not."""
    run, library, outside = places
    return {
        str(run / "red.png"): 1, str(library / "lib.inc"): 1,
        str(outside / "secret.inc"): 0, "/etc/passwd": 0, "/proc/self/status": 0, str(REPO / "README.md"): 0,
        # not blocked: system software POV-Ray needs to start (povray.SYSTEM_PATHS)
        str(Path(REAL).resolve()): 1, "/sys/devices/system/cpu/online": 1,
    }


def visibility(places, paths) -> dict[str, int]:
    """Measured with POV-Ray's file_exists() in one render: path -> 1 or 0."""
    run = places[0]
    paths = list(paths)
    body = "".join(f'#debug concat("PROBE {i} ", str(file_exists("{p}"), 0, 0), "\\n")\n' for i, p in enumerate(paths))
    render_in(places, body)
    log = (run / "scene.log").read_text().splitlines()
    return {paths[int(i)]: int(v) for _, i, v in (line.split() for line in log if line.startswith("PROBE "))}


@pytest.mark.requires_landlock
def test_what_a_scene_can_see(places):
    expected = expected_visibility(places)
    assert visibility(places, expected) == expected


def test_povray_ini_in_the_run_folder_is_not_read(places):
    run, _, _ = places
    probe = '#ifdef (FromIni) #error "povray.ini read" #end\n'  # short: POV-Ray wraps long messages
    with pytest.raises(PovrayError, match="directive: povray.ini read"):
        render_in(places, "#declare FromIni = 1;\n" + probe)  # the probe fires where FromIni exists
    (run / "povray.ini").write_text("Declare=FromIni=1\n")
    image = render_in(places, probe)
    np.testing.assert_array_equal(image, [[[0.25, 0.5, 1.0]] * 2])  # GOOD's background, rendered


def test_private_home_holds_a_restrictive_povray_conf(tmp_path):
    """POV-Ray 3.7.0 ignores it (FS#326), a build with that bug fixed would honour it."""
    run, library = tmp_path / "run", tmp_path / "lib;odd"
    home = tmp_path / "home"
    job = RenderJob(scene=run / "scene.pov", workdir=run, width=2, height=1, library_paths=(library,))
    args, env = povray.confined_command(job, REAL, run / "scene.exr", home)
    conf = (home / ".povray" / "3.7" / "povray.conf").read_text().splitlines()
    assert conf[1:6] == ["[File I/O Security]", "restricted", "[Shellout Security]", "forbidden", "[Permitted Paths]"]
    assert conf[6:] == [f'read* = "{run.resolve()}"', f'read+write* = "{run.resolve()}"']  # ';' cannot be written
    assert env["HOME"] == str(home) and env["POVINI"] == str(home / "povray.ini")
    assert not {"POV_TEMP_DIR", "DISPLAY"} & set(env)


def test_without_landlock_auto_warns_and_require_refuses(monkeypatch):
    monkeypatch.setattr(povray, "landlock_abi", lambda: 0)  # a kernel without Landlock
    monkeypatch.setenv(povray.SANDBOX_ENV, "require")
    with pytest.raises(PovrayError, match="cannot be confined"):
        povray.sandbox_status()
    monkeypatch.setenv(povray.SANDBOX_ENV, "auto")
    povray._warn_unconfined.cache_clear()
    with pytest.warns(RuntimeWarning, match="without file-access confinement"):
        assert povray.sandbox_status()["mechanism"] == "none"
    monkeypatch.setenv(povray.SANDBOX_ENV, "sometimes")
    with pytest.raises(PovrayError, match="must be one of"):
        povray.sandbox_status()
