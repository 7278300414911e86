"""Run the bad inputs and injected faults and write results/robustness.md.

    .venv/bin/python scripts/robustness_report.py        # needs POV-Ray 3.7; a few minutes

The cases are the test suite's own tables and helpers (tests/test_bad_input.py,
tests/test_faults.py, tests/test_spectra.py, tests/test_single_scattering_render.py,
tests/test_reproducibility.py): the tests assert what must happen, this script
runs the same cases through the public API and the command line and records
what did happen.  It works in a temporary folder and writes only
results/robustness.md (atomically: a temporary file renamed into place).
"""

from __future__ import annotations

import contextlib
import hashlib
import re
import io
import os
import platform
import signal
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import test_bad_input as bad_input  # noqa: E402
import test_faults as faults  # noqa: E402
import test_reproducibility as repro  # noqa: E402
import test_spectra as spectra_tests  # noqa: E402
from harness.render import povray  # noqa: E402
from harness.io import spectra  # noqa: E402
from harness.render.cache import RenderCache  # noqa: E402
from harness.cli import main  # noqa: E402
from harness.report.tables import markdown_lines  # noqa: E402
from harness.render.forward import forward  # noqa: E402
from harness.io.params_csv import read_params_csv  # noqa: E402
from harness.model.params import LeafParams, ParameterError  # noqa: E402
from harness.io.spectra import SpectraError, read_spectra  # noqa: E402
from test_single_scattering_render import NEGATIVE, NOT_FINITE_REAL_NUMBERS  # noqa: E402

OUT = REPO / "results" / "robustness.md"


class Report:
    def __init__(self, tmp: Path):
        self.tmp = str(tmp)
        self.lines: list[str] = []

    def text(self, *paragraphs: str) -> None:
        for p in paragraphs:
            self.lines += [p, ""]

    def table(self, header: list[str], rows: list[list]) -> None:
        self.lines += markdown_lines(header, [[self.cell(v) for v in row] for row in rows])
        self.lines.append("")

    def cell(self, value) -> str:
        text = str(value).replace(self.tmp, "<tmp>").replace(str(REPO), "<repo>")
        text = " ".join(text.split())
        if len(text) > 300:
            text = text[:297] + "..."
        return text.replace("|", "\\|")


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")


def first_line(text: str) -> str:
    return text.strip().splitlines()[0] if text.strip() else ""


def cli(argv: list[str]) -> tuple[int, str]:
    """``main(argv)`` in this process: (exit status, stderr without the progress bar)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(argv)
    return code, "\n".join(line for line in err.getvalue().splitlines() if "rendering [" not in line)


def leftovers(*folders: Path) -> str:
    files = [p for folder in folders if folder.exists() for p in folder.rglob("*") if p.is_file()]
    return "nothing" if not files else f"{len(files)} file(s)"


def povray_error_line(message: str) -> str:
    """What POV-Ray said that made it stop (``message`` already unwrapped): its Parse Error line,
    else its last 'Possible Parse Error' and the fatal error."""
    lines = message.splitlines()
    errors = [line.split("Parse Error: ", 1)[1] for line in lines if "Parse Error: " in line]
    final = [e for line, e in zip([l for l in lines if "Parse Error: " in l], errors) if "Possible" not in line]
    fatal = [line for line in lines if line.startswith("Fatal error")]
    if final:
        return final[-1]
    return "; ".join([*errors[-1:], *fatal[-1:]]) or first_line(message)


def sparse(path: Path, size: int) -> Path:
    """A file of ``size`` bytes that occupies no disk (nothing written, nothing to read)."""
    with open(path, "wb") as handle:
        handle.truncate(size)
    return path


def refusal(call, error: type[Exception]) -> str:
    """``call()``'s error message, or ACCEPTED."""
    try:
        call()
    except error as err:
        return str(err)
    return "ACCEPTED"


def outcome_of(message: str) -> str:
    """First and last line of a multi-line error (the cause, and what the harness did)."""
    lines = [line for line in message.strip().splitlines() if line.strip()]
    return lines[0] if len(lines) < 2 else f"{lines[0]} [...] {lines[-1]}"


# --- sections -------------------------------------------------------------------------------------


def parameter_files(r: Report, tmp: Path) -> None:
    r.text("## Bad parameter files", "Each file is given to `harness.io.params_csv.read_params_csv` and to "
           "`python -m harness forward FILE` (in process, `harness.cli.main`, which reads it with the "
           "same function); the last column shows what it left in `--results` and `--cache` (must be "
           "nothing).")
    rows = []
    for case, data, _, _ in bad_input.BAD_PARAM_FILES:
        folder = tmp / "params" / case
        folder.mkdir(parents=True)
        path = folder / "leaves.csv"
        path.write_bytes(data)
        reader = refusal(lambda: read_params_csv(path), ParameterError)
        code, err = cli(["forward", str(path), "--results", str(folder / "results"), "--cache", str(folder / "cache")])
        rows.append([case, repr(data[:60]), reader, code, first_line(err) or "(none)",
                     leftovers(folder / "results", folder / "cache")])
    huge = sparse(tmp / "params" / "huge.csv", bad_input.params_module.MAX_PARAMS_FILE_BYTES + 1)
    rows.append(["over the size cap (sparse, unread)", f"{huge.stat().st_size} bytes",
                 refusal(lambda: read_params_csv(huge), ParameterError), "", "", ""])
    r.table(["case", "file (first bytes)", "read_params_csv", "CLI exit", "CLI message", "left behind"], rows)


def spectra_files(r: Report, tmp: Path) -> None:
    r.text("## Bad spectra files", "`harness.io.spectra.read_spectra` on each file of "
           "`tests/test_spectra.py::BAD_FILES`, then the value checks (one bad row added to a good "
           "CSV; `wavelength_range_nm=(400, 2450)` stands for a coefficient table).  `python -m harness "
           "loop FILE` reads spectra with the same function; its exit status on a bad file is tested in "
           "`tests/test_loop_cli.py`.")
    rows = []
    cases = [(p.id, *p.values[:2]) for p in spectra_tests.BAD_FILES]
    good = spectra_tests.GOOD_CSV
    cases += [
        ("NaN cell", "x.csv", good + "402,nan,0.1\n"),
        ("infinite cell", "x.csv", good + "402,0.1,inf\n"),
        ("negative R", "x.csv", good + "402,-0.01,0.1\n"),
        ("T above 1", "x.csv", good + "402,0,1.0001\n"),
        ("R + T above 1 + tolerance", "x.csv", good + "402,0.6,0.42\n"),
        ("R + T within tolerance", "x.csv", good + "402,0.5,0.505\n"),
        ("duplicate wavelength", "x.csv", good + "401,0.1,0.1\n"),
        ("unsorted wavelength", "x.csv", good + "399,0.1,0.1\n"),
        ("outside the coefficient table", "x.csv", good + "2451,0.1,0.1\n"),
        ("short row", "x.csv", good + "402,0.1\n"),
        ("empty file", "x.toml", ""),
    ]
    for case, name, text in cases:
        folder = tmp / "spectra" / slug(case)
        folder.mkdir(parents=True)
        path = folder / name
        path.write_text(text)
        rows.append([case, refusal(lambda: read_spectra(path, wavelength_range_nm=bad_input.TABLE), SpectraError)])
    huge = sparse(tmp / "spectra" / "huge.csv", spectra.MAX_FILE_BYTES + 1)
    rows.append(["over the size cap (sparse, unread)", refusal(lambda: read_spectra(huge), SpectraError)])
    r.table(["case", "read_spectra"], rows)
    # The cost the cap bounds: a file just under it, of valid rows.
    big = tmp / "spectra" / "big.csv"
    n = (spectra.MAX_FILE_BYTES - 64) // len("1234.567890,0.1,0.2\n")
    big.write_text("wavelength_nm,reflectance,transmittance\n"
                   + "".join(f"{400 + i * 1e-3:011.6f},0.1,0.2\n" for i in range(n)))
    start = time.perf_counter()
    read_spectra(big)
    r.text(f"A valid CSV just under the cap ({big.stat().st_size} bytes, {n} rows) reads in "
           f"{time.perf_counter() - start:.1f} s.")


def instrument_files(r: Report, tmp: Path) -> None:
    """Valid files as other instruments write them: what is read, and what the loop would fit."""
    from harness.loop.runner import LoopConfig, select_wavelengths

    r.text("## Files from other instruments",
           "Valid spectra as other instruments and pipelines write them, read by `read_spectra` with no "
           "wavelength range (as `python -m harness loop FILE` reads them), and the points the loop fits at "
           "its default 5 nm step in 400-2450 nm (`harness.loop.runner.select_wavelengths`; "
           "`tests/test_runner.py` and `tests/test_loop_cli.py` put such leaves through the loop).")
    wl1 = np.arange(400.0, 2501.0)
    shape = 0.05 + 0.4 / (1 + np.exp(-(wl1 - 720.0) / 15.0))
    cases = {
        "ASD-like, 350-2500 nm at 1 nm": np.arange(350.0, 2501.0),
        "every 2 nm": np.arange(400.0, 2501.0, 2.0),
        "every 3 nm": np.arange(400.0, 2501.0, 3.0),
        "every 10 nm": np.arange(400.0, 2501.0, 10.0),
        "irregular pixels, 1.37 nm from 400.3 nm": 400.3 + 1.37 * np.arange(1533),
        "in micrometres": wl1 / 1000.0,
    }
    rows = []
    for case, wl in cases.items():
        values = np.interp(wl, wl1, shape)
        path = tmp / "instruments" / f"{slug(case)}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("wavelength,R,T\n" + "".join(f"{w:.6g},{v:.5f},{v / 2:.5f}\n" for w, v in zip(wl, values)))
        try:
            leaf = read_spectra(path)
        except SpectraError as e:
            rows.append([case, wl.size, first_line(str(e)).replace(str(tmp), "<tmp>"), "-"])
            continue
        fitted = int(select_wavelengths(leaf.wavelength_nm, LoopConfig()).sum())
        rows.append([case, wl.size, "read", fitted if fitted >= 20 else
                     f"{fitted}: the loop refuses the leaf{spectra.micrometre_hint(leaf.wavelength_nm)}"])
    noisy = tmp / "instruments" / "negative.csv"
    noisy.write_text("wavelength,R,T\n400,0.05,-0.0004\n401,0.05,0.0003\n402,0.05,-0.0061\n")
    rows.append(["T -0.0004 (noise) and -0.0061", 3, refusal(lambda: read_spectra(noisy), SpectraError), "-"])
    percent = tmp / "instruments" / "percent.csv"
    percent.write_text("wavelength,R,T\n400,5.1,-0.09\n401,5.2,0.1\n")
    rows.append(["in percent, noise below 0 at 400 nm", 2, refusal(lambda: read_spectra(percent), SpectraError), "-"])
    r.table(["file", "rows", "read_spectra", "points the loop fits"], rows)


def parameter_values(r: Report, tmp: Path) -> None:
    r.text("## Parameter values that are not numbers or out of bounds",
           "`LeafParams(sigma_a=VALUE, sigma_s=0.2)` for the values of "
           "`tests/test_single_scattering_render.py` (every one must be refused before any scene exists):")
    rows = []
    for name, value in {**NOT_FINITE_REAL_NUMBERS, **NEGATIVE}.items():
        rows.append([name, repr(value)[:40], refusal(lambda: LeafParams(sigma_a=value, sigma_s=0.2), ParameterError)])
    r.table(["case", "value", "ParameterError"], rows)


def render_faults(r: Report, tmp: Path) -> None:
    r.text("## POV-Ray faults", "A shell script stands in for POV-Ray (`$POVRAY`) and counts its calls; "
           "`harness.render.povray.render(job, attempts=2)`.")
    rows = []
    cases = [(f, body, 2) for f, (body, _) in faults.RENDER_FAULTS.items()]
    cases += [("hang (timeout 0.5 s)", "exec sleep 30\n", 2), ("transient: fails once", faults.TRANSIENT, 2)]
    cases += [(f"interrupted: {k}", body, 3) for k, body in faults.INTERRUPTIONS.items()]
    for case, body, attempts in cases:
        folder = tmp / "faults" / slug(case)
        folder.mkdir(parents=True)
        with pytest.MonkeyPatch.context() as mp:
            calls = faults.stand_in(folder, mp, body.format(folder=folder) if "{folder}" in body else body)
            job = faults.slow_job(folder) if case.startswith("interrupted") else faults._job(
                folder, timeout_s=0.5 if case.startswith("hang") else 60)
            start = time.perf_counter()
            try:
                image = povray.render(job, attempts=attempts)
                outcome = f"rendered {image.shape}"
            except povray.PovrayError as err:
                outcome = outcome_of(str(err))
            seconds = time.perf_counter() - start
        rows.append([case, attempts, faults._calls(calls), f"{seconds:.1f}", outcome])
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("POVRAY", "povray-that-is-not-installed")
        folder = tmp / "faults" / "missing"
        folder.mkdir(parents=True)
        (folder / "leaves.csv").write_text("sigma_a,sigma_s,g\n1,2,0\n")
        code, err = cli(["forward", str(folder / "leaves.csv"), "--results", str(folder / "results"),
                         "--cache", str(folder / "cache")])
        rows.append(["POV-Ray not installed (CLI)", "", 0, "", f"exit {code}: {first_line(err)}; left behind: "
                     f"{leftovers(folder / 'results', folder / 'cache')}"])
    r.table(["fault", "attempts allowed", "POV-Ray calls", "s", "outcome"], rows)
    folder = tmp / "faults" / "cancel_running"
    folder.mkdir(parents=True)
    got = faults.cancel_a_render(folder)
    r.text(f"`harness.render.povray.cancel_running()` while a real render runs in another thread: signalled "
           f"{got['signalled']} process(es); the render stopped {got['stop_s']:.1f} s later with: "
           f"{r.cell(outcome_of(got['error'] or 'no error'))}")

    r.text("Through `harness.render.forward.forward` (the cache must hold nothing wrong):")
    rows = []
    black = faults.GOOD.replace("<0.25, 0.5, 1>", "0")
    cases = [
        ("every render fails (exit 1)", "exit 1\n"),
        ("readable image with black whites", f"printf '%s' '{black}' > black.pov\nexec \"$REAL\" \"$@\" +Iblack.pov\n"),
    ]
    for case, body in cases:
        folder = tmp / "forward" / slug(case)
        folder.mkdir(parents=True)
        with pytest.MonkeyPatch.context() as mp:
            faults.stand_in(folder, mp, body, count=False)
            try:
                forward(faults.LEAVES, cache=RenderCache(folder / "cache"), workers=2)
                outcome = "ACCEPTED"
            except povray.PovrayError as err:
                outcome = first_line(str(err))
        rows.append([case, outcome, len(faults._entries(folder / "cache"))])
    r.table(["fault", "error", "cache entries after"], rows)


def cache_damage(r: Report, tmp: Path) -> None:
    r.text("## Damaged cache entries", "A sound entry is written with `RenderCache.put`, damaged, and read "
           "with `RenderCache.get` (None means: render again and overwrite):")
    rows = []
    for kind in faults.DAMAGE:
        cache = RenderCache(tmp / "damage" / kind)
        key = "ab" + "1" * 62
        cache.put(key, {"x": np.arange(200.0)})
        faults._corrupt(kind, cache._path(key), cache)
        rows.append([kind, "None (miss)" if cache.get(key) is None else "RETURNED"])
    r.table(["damage", "get()"], rows)
    folder = tmp / "damage" / "rerender"
    forward(faults.LEAVES, cache=RenderCache(folder), workers=1)
    (entry,) = faults._entries(folder)
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
    again = forward(faults.LEAVES, cache=RenderCache(folder), workers=1)
    r.text(f"Through `forward`: a truncated entry of a real render is rendered again "
           f"(cached={again.renders[0].cached}) and rewritten whole "
           f"(readable afterwards: {RenderCache(folder).get(entry.stem) is not None}).")


def interruptions_and_concurrency(r: Report, tmp: Path) -> None:
    r.text("## Interrupted runs and two runs at once",
           f"`python -m harness forward` on {faults.TILES_PER_RENDER + 1} leaves of distinct g "
           f"(two renders: {faults.TILES_PER_RENDER} tiles and 1), `--workers 3`, as subprocesses.")
    params = faults.write_params_csv(tmp / "leaves.csv")
    start = time.perf_counter()
    reference = faults.reference_run(tmp / "reference", params)
    r.text(f"Uninterrupted reference run from an empty cache: {time.perf_counter() - start:.1f} s, "
           f"rt.csv sha256 {hashlib.sha256(reference).hexdigest()[:16]}.")
    rows = []
    for sig in (signal.SIGINT, signal.SIGKILL):
        got = faults.interrupt_and_resume(tmp / f"interrupt-{sig.name}", params, sig)
        rows.append([
            f"{sig.name} to the process group once one render is cached", got["exit"], f"{got['exit_s']:.1f}",
            got["entries_after_kill"], got["temporaries_after_kill"], got["results_after_kill"] or "nothing",
            got["resumed_exit"], got.get("cached"), got.get("table") == reference,
        ])
    r.table(["interruption", "exit", "s to exit", "cache entries", "temp files", "in results/",
             "rerun exit", "rerun renders cached", "table identical to reference"], rows)
    got = sigint_to_the_process_alone(tmp / "sigint-alone", params)
    r.text(f"SIGINT to the Python process alone (not its group; POV-Ray keeps running), with every "
           f"render followed by an 8 s hang: exit {got['exit']} after {got['exit_s']:.1f} s, "
           f"{got['entries']} render(s) cached (each complete), last stderr line: `{got['last']}`.  "
           "The in-process backend waits for its in-flight renders before the KeyboardInterrupt "
           "ends the run; `harness.render.povray.cancel_running()` (above) is there for harness/render/backend.py to "
           "call on KeyboardInterrupt, which would stop them at once.")
    got = faults.two_runs_at_once(tmp / "twice", params)
    r.text(f"Two runs at once on one cache: exits {got['exits']}; tables identical to the reference: "
           f"{[t == reference for t in got['tables']]}; cache entries {got['entries']}, readable "
           f"{got['sound_entries']}, temporary files left {got['temporaries']}.")
    got = faults.hammer(tmp / "hammer")
    r.text(f"Two processes writing one key 30 times each (2.4 MB arrays) while a third reads it: "
           f"{got['reads']} whole reads, {got['bad_reads']} partial or mixed; files left {got['files']}.")


def sigint_to_the_process_alone(root: Path, params: Path) -> dict:
    root.mkdir(parents=True)
    script = root / "povray-slow.sh"
    script.write_text(f'#!/bin/sh\n[ "$1" = --version ] && exec "{faults.REAL}" --version\n'
                      f'"{faults.REAL}" "$@"\nexec sleep 8\n')
    script.chmod(0o755)
    run = faults.forward_cli(params, root / "results", root / "c",
                             env={"POVRAY": str(script), povray.SANDBOX_ENV: "off"})
    time.sleep(4)
    sent = time.monotonic()
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=120)
    return {"exit": run.returncode, "exit_s": time.monotonic() - sent, "entries": len(faults._entries(root / "c")),
            "last": (err.strip().splitlines() or [""])[-1]}


def file_access(r: Report, tmp: Path) -> None:
    status = povray.sandbox_status()
    r.text("## What a scene may read and write",
           f"Confinement: `{status}`.", "POV-Ray 3.7's own `[File I/O Security] restricted` is never enforced "
           "on Unix (a typo in its conf parser, POV-Ray FS#326 / github.com/POV-Ray/povray/issues/158), "
           "so the harness confines POV-Ray with Landlock (see `harness/render/povray.py`).  Each scene below "
           "is rendered in a run folder with a library folder on `+L`:")
    rows = []
    for case in faults.OUTSIDE_ACCESS:
        places = faults.make_places(tmp / "access" / case)
        error, unchanged = faults.outside_access(places, case)
        rows.append([case, faults.OUTSIDE_ACCESS[case][0].strip(), "refused" if error else "ALLOWED",
                     povray_error_line(error) if error else "", "yes" if unchanged else "NO"])
    r.table(["case", "scene text", "outcome", "POV-Ray says", "files outside unchanged"], rows)
    places = faults.make_places(tmp / "access" / "probe")
    extra = ["/usr/share/doc/povray/README.Debian", "/usr/lib/os-release", "/etc/hostname", "/root", "/tmp",
             "/dev/null", str(Path(sys.executable).resolve())]
    paths = [*faults.expected_visibility(places), *(p for p in extra if os.path.exists(p))]
    seen = faults.visibility(places, paths)
    r.text("`file_exists()` from a confined scene (1: the scene can open it):")
    r.table(["path", "file_exists"], [[p, seen.get(p, "?")] for p in paths])


def reproducibility(r: Report, tmp: Path) -> None:
    r.text("## The same command twice", "Each run from its own empty cache, as subprocesses:")
    rows = []
    runs = {
        "validate": lambda root: ["validate", "--results", root / "results", "--cache", root / "c"],
        "forward": lambda root: ["forward", root.parent / "leaves.csv", "--results", root / "results",
                                 "--cache", root / "c"],
    }
    (tmp / "repro").mkdir()
    (tmp / "repro" / "leaves.csv").write_text(repro.LEAVES)
    for name, argv in runs.items():
        digests = []
        for k in (1, 2):
            root = tmp / "repro" / f"{name}{k}"
            done = faults.cli(*argv(root))
            _, err = done.communicate(timeout=600)
            if done.returncode not in (0, 1):
                raise RuntimeError(err)
            folder = next((root / "results").iterdir())
            digests.append({p.name: hashlib.sha256(p.read_bytes()).hexdigest()[:16]
                            for p in sorted(folder.iterdir()) if p.name not in ("manifest.json", "run.json")})
        for output in digests[0]:
            rows.append([name, output, digests[0][output], digests[1][output], digests[0][output] == digests[1][output]])
    r.table(["command", "output", "sha256 run 1", "sha256 run 2", "identical"], rows)
    r.text("`manifest.json` differs between the runs only in the command's paths (each run here has its own "
           "folders; a rerun of the same command writes it byte for byte), and `run.json` holds what must "
           "differ (cache hits, render wall times); the manifest records `povray_version`, `povray_binary`, `povray_sandbox`, "
           "`scene_files_sha256`, `packages`, `media_quality`, `parameters` (values, up to 1000 sets) "
           "and `parameters_sha256`, `seeds` (no scene calls seed() or rand(); media jitter is 0), "
           "`renders` (cache keys) and `rerun`.")


def main_report() -> None:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="robustness-") as tmp_name:
        tmp = Path(tmp_name)
        r = Report(tmp)
        r.text(
            "# Robustness: bad input, injected faults, and what happened",
            "Written by `scripts/robustness_report.py`.  Rerun it with "
            "`.venv/bin/python scripts/robustness_report.py` from the repository root (needs POV-Ray 3.7; "
            "it works in a temporary folder and rewrites only this file).  The tests that assert these "
            "outcomes are `tests/test_bad_input.py`, `tests/test_faults.py`, `tests/test_reproducibility.py`, "
            "`tests/test_spectra.py` and `tests/test_povray_faults.py`.  Temporary paths are shown as `<tmp>`.",
            f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: POV-Ray {povray.povray_version()}, "
            f"Linux {platform.release()} (Landlock ABI {povray.landlock_abi()}), Python {platform.python_version()}, "
            f"numpy {np.__version__}, {os.cpu_count()} CPUs.",
        )
        for section in (parameter_files, parameter_values, spectra_files, instrument_files, render_faults, cache_damage,
                        interruptions_and_concurrency, file_access, reproducibility):
            section(r, tmp)
        r.text(f"Report written in {time.perf_counter() - start:.0f} s.")
        text = "\n".join(r.lines).rstrip() + "\n"
    OUT.parent.mkdir(exist_ok=True)
    handle, staging = tempfile.mkstemp(dir=OUT.parent, prefix=".robustness-", suffix=".md")
    with os.fdopen(handle, "w") as stream:
        stream.write(text)
    os.replace(staging, OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main_report()
