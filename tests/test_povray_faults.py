"""Fault paths of the POV-Ray runner and the cache (real binary, bad scenes)."""

import stat

import numpy as np
import pytest

from harness.render import povray
from harness.render.cache import RenderCache, cache_key
from harness.render.povray import PovrayError, RenderJob


def _job(tmp_path, text, **kw):
    scene = tmp_path / "scene.pov"
    scene.write_text(text)
    return RenderJob(scene=scene, workdir=tmp_path, width=2, height=1, library_paths=(), **kw)


GOOD = "#version 3.7;\nbackground { rgb <0.25, 0.5, 1> }\ncamera { location -z look_at 0 }\n"


def test_render_returns_background_colour(tmp_path):
    image = povray.render(_job(tmp_path, GOOD))
    assert image.shape == (1, 2, 3)
    np.testing.assert_array_equal(image[0, 0], [0.25, 0.5, 1.0])  # exact in half floats


def test_parse_error_is_reported_with_povray_message(tmp_path):
    with pytest.raises(PovrayError, match="exited with status") as info:
        povray.render(_job(tmp_path, "#version 3.7;\nbox { <0,0,0> }\n"))
    assert "Parse Error" in str(info.value)


def test_missing_binary_names_the_install_command(monkeypatch):
    monkeypatch.setenv("POVRAY", "povray-that-does-not-exist")
    with pytest.raises(PovrayError, match="apt-get install povray"):
        povray.povray_binary()


def _stand_in_povray(tmp_path, monkeypatch, script):
    """Put a shell script in POV-Ray's place: the only way to inject these faults on demand."""
    fake = tmp_path / "fake-povray.sh"
    fake.write_text("#!/bin/sh\n" + script)
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("POVRAY", str(fake))


def test_timeout_is_retried_then_reported(tmp_path, monkeypatch):
    # counts its calls in the run's folder; exec, so that the kill reaches the sleep.  2 s, not
    # less: on a loaded machine (load 20 on 2 cores) the shell took over 0.5 s to reach its echo
    _stand_in_povray(tmp_path, monkeypatch, f'echo >> "{tmp_path}/calls"\nexec sleep 30\n')
    with pytest.raises(PovrayError, match="timed out after 2.0 s .*2 attempt"):
        povray.render(_job(tmp_path, GOOD, timeout_s=2.0), attempts=2)
    assert len((tmp_path / "calls").read_text().splitlines()) == 2


def test_exit_zero_without_image_is_an_error(tmp_path, monkeypatch):
    _stand_in_povray(tmp_path, monkeypatch, "exit 0\n")
    with pytest.raises(PovrayError, match="no readable image"):
        povray.render(_job(tmp_path, GOOD))


def test_truncated_image_is_an_error(tmp_path, monkeypatch):
    # Renders with the real binary, then truncates the EXR before the harness reads it.
    real = povray.povray_binary()
    _stand_in_povray(
        tmp_path,
        monkeypatch,
        f'"{real}" "$@" || exit $?\nfor a in "$@"; do case "$a" in +O*) f="${{a#+O}}";; esac; done\n'
        'head -c 40 "$f" > "$f.part" && mv "$f.part" "$f"\n',
    )
    with pytest.raises(PovrayError, match="no readable image"):
        povray.render(_job(tmp_path, GOOD))


def test_cache_round_trip_and_corrupt_entry_is_a_miss(tmp_path):
    cache = RenderCache(tmp_path)
    key = cache_key({"a": 1})
    assert cache.get(key) is None
    cache.put(key, {"x": np.arange(3.0)})
    np.testing.assert_array_equal(cache.get(key)["x"], [0.0, 1.0, 2.0])
    path = tmp_path / key[:2] / f"{key}.npz"
    path.write_bytes(b"not a zip")
    assert cache.get(key) is None
    assert not [p for p in path.parent.iterdir() if p.suffix == ".tmp"]


def test_cache_key_depends_on_every_field():
    base = {"scene": "a", "n": 1}
    assert cache_key(base) == cache_key({"n": 1, "scene": "a"})
    assert cache_key(base) != cache_key({"scene": "a", "n": 2})


def _flaky_version(tmp_path, failures: int, banner: str = "POV-Ray 3.7.0.10.unofficial") -> str:
    """A stand-in ``povray --version`` that fails its first ``failures`` calls (a counter file),
    printing a message on each stream and exiting 3, then prints ``banner``."""
    fake = tmp_path / f"flaky-povray-{failures}.sh"
    fake.write_text(
        "#!/bin/sh\n"
        f'n=$(cat "{tmp_path}/count" 2>/dev/null || echo 0); n=$((n + 1)); echo $n > "{tmp_path}/count"\n'
        f'if [ "$n" -le {failures} ]; then echo "out: busy $n"; echo "err: no licence $n" >&2; exit 3; fi\n'
        f'echo "{banner}" >&2\n'
    )
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    return str(fake)


def _calls(tmp_path) -> int:
    return int((tmp_path / "count").read_text())


def test_version_check_retries_a_failed_call(tmp_path):
    # fails once, answers the second time: one retry after the backoff
    assert povray._version_of(_flaky_version(tmp_path, 1), backoff_s=0.01) == "3.7.0.10.unofficial"
    assert _calls(tmp_path) == 2


def test_version_check_reports_what_povray_printed(tmp_path):
    with pytest.raises(PovrayError) as info:
        povray._version_of(_flaky_version(tmp_path, 5), attempts=3, backoff_s=0.01)
    message = str(info.value)
    assert "could not read a POV-Ray version" in message and "(3 attempts)" in message
    for n in (1, 2, 3):
        assert f"attempt {n}: exit status 3" in message
        assert f"out: busy {n}" in message and f"err: no licence {n}" in message
    assert _calls(tmp_path) == 3


def test_version_check_does_not_retry_a_wrong_version(tmp_path):
    with pytest.raises(PovrayError, match="3.7 is required, found 3.8.0"):
        povray._version_of(_flaky_version(tmp_path, 0, banner="POV-Ray 3.8.0-beta"), backoff_s=0.01)
    assert _calls(tmp_path) == 1


def test_version_check_timeout_is_retried_and_named(tmp_path):
    fake = tmp_path / "silent-povray.sh"
    fake.write_text(f'#!/bin/sh\necho >> "{tmp_path}/calls"\nexec sleep 30\n')
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    with pytest.raises(PovrayError, match="attempt 2: no answer within 0.2 s"):
        povray._version_of(str(fake), attempts=2, backoff_s=0.01, timeout_s=0.2)
    assert len((tmp_path / "calls").read_text().splitlines()) == 2
