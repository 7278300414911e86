"""Long-lived POV-Ray processes (harness.render.server): same pixels as one-shot renders,
bounded waits, failures and recovery, confinement, and the backends that use them."""

import dataclasses
import os
import threading
import time

import numpy as np
import pytest

from harness.model.params import LeafParams
from harness.render import povray, server
from harness.render.backend import InProcessBackend
from harness.render.cache import RenderCache
from harness.render.forward import forward
from harness.render.povray import PovrayError, RenderJob
from harness.scene.batch import BATCH_SCENE, SCENE_DIR, MediaQuality, batch_include, image_size, pack_tiles
from harness.scene.transport import TRANSPORT_SCENE, TransportBatch, transport_include

pytestmark = pytest.mark.requires_povray

GOOD = "#version 3.7;\nbackground { rgb <0.25, 0.5, 1> }\ncamera { location -z look_at 0 }\n"
#: A small lit sphere seen in perspective: every pixel depends on the image size.
SPHERE = ("#version 3.7;\ncamera { location <0, 0, -3> look_at 0 }\nlight_source { <2, 4, -3> rgb 1 }\n"
          "sphere { 0, 1 pigment { rgb <1, 0.5, 0.2> } }\n")
#: Parses for seconds (about 2e6 loop steps a second): a frame still running when it is killed.
SLOW = "#version 3.7;\n#declare I = 0; #while (I < 3e7) #declare I = I + 1; #end\n" + GOOD.split("\n", 1)[1]


def _scene_job(tmp_path, text, name="scene", **kw):
    folder = tmp_path / name
    folder.mkdir()
    (folder / "scene.pov").write_text(text)
    kw.setdefault("timeout_s", 60.0)
    return RenderJob(scene=folder / "scene.pov", workdir=folder, width=kw.pop("width", 2),
                     height=kw.pop("height", 1), library_paths=(folder,), **kw)


def _batch_job(tmp_path, name, sets, quality, seed):
    rng = np.random.default_rng(seed)
    params = LeafParams(rng.uniform(0.05, 3, sets), rng.uniform(0.05, 6, sets), rng.choice([-0.3, 0.0, 0.5], sets))
    tiles = pack_tiles(params)
    folder = tmp_path / name
    folder.mkdir()
    (folder / "batch.inc").write_text(batch_include(tiles, quality))
    width, height = image_size(tiles)
    return RenderJob(scene=SCENE_DIR / BATCH_SCENE, workdir=folder, width=width, height=height,
                     library_paths=(SCENE_DIR,), timeout_s=60.0, mesh_row=True)


def _server_of(pool, job):
    (one,) = [s for s in pool.servers if s.key == server.server_key(job, povray.povray_binary())]
    return one


@pytest.fixture(scope="module")
def pool():
    with server.ServerPool(per_key=1) as shared:
        yield shared


def test_batch_frames_are_bit_identical_to_one_shot_renders(tmp_path, pool):
    # every media method (1: sample positions without jitter; 3: adaptive), widths of one
    # widened process (MIN_ROW_WIDTH pixels), and frames after the first: each decoded EXR equals the
    # one-shot render's to the bit
    jobs = [_batch_job(tmp_path, f"b{k}", sets, MediaQuality(method=method), seed=k)
            for k, (sets, method) in enumerate([(7, 1), (25, 2), (40, 3), (13, 1), (31, 2)])]
    served = [pool.render(job) for job in jobs]
    one = _server_of(pool, jobs[0])
    assert one.key.width == server.MIN_ROW_WIDTH and all(_server_of(pool, job) is one for job in jobs)
    assert one.frames >= len(jobs) and one.starts == 1  # one process, one frame per job
    assert all("render server" in (job.workdir / "leaf_batch.log").read_text() for job in jobs)
    for job, image in zip(jobs, served):
        alone = povray.render_one_shot(job)
        assert image.shape == alone.shape == (1, job.width, 3)
        assert np.array_equal(image, alone), job.workdir.name


@pytest.mark.parametrize("mesh_row", [False, True], ids=["own width", "widened"])
def test_transport_frames_are_bit_identical_to_one_shot_renders(tmp_path, pool, mesh_row):
    # the successive orders' scene: rays leaving and crossing an emitting slab, up and down
    heights = np.linspace(0, 1, 9)
    rays = [(0.0, 0.5, 2.0, (0.0, 0.5001, 0.0), (0.6, -0.8, 0.0)), (0.25, 1.0, 2.0, (0.0, 0.2499, 0.0), (0.0, 1.0, 0.0)),
            (0.0, 1.0, 2.0, (0.0, 1.0001, 0.0), (0.0, -1.0, 0.0))]
    batch = TransportBatch(heights=heights, extinction=np.array([[1.5, 0.5, 3.0]]),
                           source=np.linspace(0.1, 1, 27).reshape(1, 9, 3), ray_tile=np.zeros(3, dtype=int),
                           ray_bottom=np.array([r[0] for r in rays]), ray_top=np.array([r[1] for r in rays]),
                           ray_half_width=np.array([r[2] for r in rays]), ray_origin=np.array([r[3] for r in rays]),
                           ray_direction=np.array([r[4] for r in rays]))
    (tmp_path / "transport.inc").write_text(transport_include(batch, MediaQuality()))
    job = RenderJob(SCENE_DIR / TRANSPORT_SCENE, tmp_path, batch.ray_count, 1, (SCENE_DIR,), timeout_s=60.0,
                    mesh_row=mesh_row)
    served = [pool.render(job) for _ in range(2)]
    alone = povray.render_one_shot(job)
    assert alone.max() > 0
    assert all(np.array_equal(image, alone) for image in served)


def test_perspective_frames_match_one_shot_at_their_own_size(tmp_path, pool):
    jobs = [_scene_job(tmp_path, SPHERE, f"s{k}", width=8, height=8) for k in range(2)]
    served = [pool.render(job) for job in jobs]
    alone = povray.render_one_shot(jobs[0])
    assert alone[..., 0].std() > 0  # an image with structure, not a flat background
    for image in served:
        assert np.array_equal(image, alone)


def test_scene_reading_the_frame_clock_renders_one_shot(tmp_path):
    job = _scene_job(tmp_path, GOOD.replace("rgb <0.25", "rgb <0.25 + clock"))
    assert "clock" in server.servable(job)
    with server.ServerPool() as own:
        image = own.render(job)
        assert own.servers == []
    np.testing.assert_array_equal(image[0, 0], [0.25, 0.5, 1.0])


def test_scene_that_opens_files_or_names_its_folder_renders_one_shot(tmp_path):
    writes = _scene_job(tmp_path, '#fopen F "note.txt" write\n#fclose F\n' + GOOD, "writes")
    assert "#fopen" in server.servable(writes)
    named = _scene_job(tmp_path, GOOD, "named")
    (named.workdir / "extra.inc").write_text(f'#include "{named.workdir / "other.inc"}"\n')
    assert "names the working folder" in server.servable(named)


def test_scene_outside_the_library_paths_renders_one_shot(tmp_path):
    job = _scene_job(tmp_path, GOOD)
    job = RenderJob(job.scene, job.workdir, 2, 1, library_paths=(), timeout_s=60.0)
    assert "not a library path" in server.servable(job)


def test_idle_server_waits_without_using_a_core(tmp_path, pool):
    # measured: 0 clock ticks in 2 s (blocked in open() on the FIFO gate; POV-Ray's own
    # threads wake every 50 ms for microseconds); a busy-wait would use 100%
    job = _scene_job(tmp_path, GOOD)
    pool.render(job)
    process = _server_of(pool, job)
    time.sleep(0.3)
    before, start = _cpu_ticks(process.pid), time.monotonic()
    time.sleep(1.0)
    used = (_cpu_ticks(process.pid) - before) / os.sysconf("SC_CLK_TCK") / (time.monotonic() - start)
    assert used < 0.05
    assert process.ready()


def _cpu_ticks(pid: int) -> int:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def test_killed_process_is_restarted_by_the_next_render(tmp_path, pool):
    job = _scene_job(tmp_path, GOOD)
    pool.render(job)
    process = _server_of(pool, job)
    starts = process.starts
    os.kill(process.pid, 9)  # while idle
    # the kill is asynchronous: under load the process can still look alive when the next job
    # arrives, and that job then dies with it and renders one-shot (a different path)
    _wait_until_dead(process)
    np.testing.assert_array_equal(pool.render(job)[0, 0], [0.25, 0.5, 1.0])
    assert process.starts == starts + 1


def test_process_killed_mid_frame_fails_that_frame_then_recovers(tmp_path, pool):
    slow = _scene_job(tmp_path, SLOW)
    pool.render(dataclasses.replace(slow, scene=_write(slow.workdir / "good.pov", GOOD)))
    process = _server_of(pool, slow)  # idle, its process started
    killer = threading.Timer(0.5, lambda: os.kill(process.pid, 9))
    killer.start()
    with pytest.raises(PovrayError, match="killed"):
        pool.render(slow, attempts=1)
    killer.join()
    assert not process.alive
    (slow.workdir / "scene.pov").write_text(GOOD)
    np.testing.assert_array_equal(pool.render(slow)[0, 0], [0.25, 0.5, 1.0])
    assert process.starts == 2


def _wait_until_dead(process, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while process.alive:
        assert time.monotonic() < deadline, f"{process!r} still alive {timeout_s} s after SIGKILL"
        time.sleep(0.01)


def _write(path, text):
    path.write_text(text)
    return path


def test_frame_that_does_not_appear_in_time_kills_the_process(tmp_path, pool):
    job = _scene_job(tmp_path, SLOW, timeout_s=0.5)
    start = time.monotonic()
    with pytest.raises(PovrayError, match=r"did not appear within 0.5 s; the process was killed"):
        pool.render(job, attempts=1)
    assert time.monotonic() - start < 5
    assert not _server_of(pool, job).alive


def test_parse_error_is_reported_and_the_next_job_renders(tmp_path, pool):
    job = _scene_job(tmp_path, "#version 3.7;\nbox { <0,0,0> }\n")
    with pytest.raises(PovrayError, match="Parse Error"):
        pool.render(job, attempts=1)
    (job.workdir / "scene.pov").write_text(GOOD)
    np.testing.assert_array_equal(pool.render(job)[0, 0], [0.25, 0.5, 1.0])
    assert _server_of(pool, job).starts == 2


@pytest.mark.requires_landlock
def test_served_scene_is_confined(tmp_path, pool, monkeypatch):
    monkeypatch.setenv(povray.SANDBOX_ENV, "require")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.inc").write_text("#declare Secret = 1;\n")
    reads = _scene_job(tmp_path, f'#include "{outside / "secret.inc"}"\n' + GOOD, "reads")
    with pytest.raises(PovrayError, match="secret.inc"):
        pool.render(reads, attempts=1)
    writes = _scene_job(tmp_path, f'#fopen F "{outside / "note.txt"}" write\n#fclose F\n' + GOOD, "writes")
    with pytest.raises(PovrayError):
        pool.render(writes, attempts=1)
    assert not (outside / "note.txt").exists()
    assert not (writes.workdir / "note.txt").exists()


def test_idle_servers_are_stopped_and_restarted_on_demand(tmp_path):
    with server.ServerPool(idle_s=0.2) as own:
        own.render(_scene_job(tmp_path, GOOD))
        deadline = time.monotonic() + 5
        while own.servers and time.monotonic() < deadline:
            time.sleep(0.05)
        assert own.servers == []
        np.testing.assert_array_equal(own.render(_scene_job(tmp_path, GOOD, "again"))[0, 0], [0.25, 0.5, 1.0])


def test_forward_through_served_backend_matches_one_shot_and_cache_keys(tmp_path):
    rng = np.random.default_rng(3)
    params = LeafParams(rng.uniform(0.1, 2, 20), rng.uniform(0.1, 4, 20), 0.2)
    results = {}
    for serve in (False, True):
        with InProcessBackend(2, serve=serve) as backend:
            results[serve] = forward(params, cache=RenderCache(tmp_path / f"cache-{serve}"), backend=backend)
    assert np.array_equal(results[True].reflectance, results[False].reflectance)
    assert np.array_equal(results[True].transmittance, results[False].transmittance)
    assert [r.cache_key for r in results[True].renders] == [r.cache_key for r in results[False].renders]
    assert not any(r.cached for r in results[True].renders)


def test_closed_pool_refuses_jobs(tmp_path):
    own = server.ServerPool()
    own.close()
    with pytest.raises(PovrayError, match="closed"):
        own.render(_scene_job(tmp_path, GOOD))


def test_render_uses_the_shared_pool_unless_switched_off(tmp_path, monkeypatch):
    job = _scene_job(tmp_path, GOOD)
    monkeypatch.setenv(server.SERVER_ENV, "on")
    povray.render(job)
    assert any(s.key == server.server_key(job, povray.povray_binary()) for s in server.default_pool().servers)
    monkeypatch.setenv(server.SERVER_ENV, "off")
    assert server.default_route() is server.ONE_SHOT
    povray.render(job)
    assert "attempt 1 of 2" in (job.workdir / "scene.log").read_text()  # a one-shot run's log
    monkeypatch.setenv(server.SERVER_ENV, "sometimes")
    with pytest.raises(PovrayError, match="must be 'on' or 'off'"):
        povray.render(job)


def test_pool_keeps_at_most_max_servers_idle(tmp_path):
    with server.ServerPool(max_servers=2) as own:
        for k in range(4):  # four sizes, four keys, one at a time
            image = own.render(_scene_job(tmp_path, GOOD, f"w{k}", width=k + 1))
            assert image.shape == (1, k + 1, 3)
        assert len(own.servers) == 2


def test_cancel_running_stops_a_served_frame_without_retry(tmp_path, pool):
    job = _scene_job(tmp_path, SLOW)
    canceller = threading.Timer(0.5, povray.cancel_running)
    canceller.start()
    with pytest.raises(PovrayError, match="not retried"):
        pool.render(job, attempts=3)
    canceller.join()
    assert _server_of(pool, job).starts == 1  # not started again for a second attempt


def test_interrupted_frame_leaves_a_clean_server(tmp_path, pool, monkeypatch):
    # a KeyboardInterrupt while waiting ends the process: its half-done frame cannot meet the next job
    job = _scene_job(tmp_path, GOOD)
    pool.render(job)
    process = _server_of(pool, job)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(server.select, "select", interrupted)
    with pytest.raises(KeyboardInterrupt):
        pool.render(job)
    assert not process.alive
    monkeypatch.undo()
    np.testing.assert_array_equal(pool.render(job)[0, 0], [0.25, 0.5, 1.0])


def test_orphaned_server_folders_are_removed(tmp_path, monkeypatch):
    monkeypatch.setattr(server.tempfile, "gettempdir", lambda: str(tmp_path))
    dead = tmp_path / f"povleaf-server-{2**22 + 7}-abc"  # above the kernel's default pid_max
    alive = tmp_path / f"povleaf-server-{os.getpid()}-abc"
    for folder in (dead, alive):
        folder.mkdir()
        os.utime(folder, (0, 0))
    server._remove_orphaned_folders()
    assert not dead.exists() and alive.exists()


def test_a_served_failure_is_retried_one_shot(tmp_path, pool, monkeypatch):
    # the server fails the frame (as a crashed POV-Ray would); the last attempt renders one-shot
    job = _scene_job(tmp_path, GOOD)
    pool.render(job)
    process = _server_of(pool, job)

    def crash(served_job):
        raise PovrayError("POV-Ray render server process died (signal 6)")

    monkeypatch.setattr(type(process), "render", lambda self, served_job: crash(served_job))
    one_shot = []
    real = povray.render_one_shot
    monkeypatch.setattr(povray, "render_one_shot", lambda j, a: one_shot.append(a) or real(j, a))
    np.testing.assert_array_equal(pool.render(job, attempts=2)[0, 0], [0.25, 0.5, 1.0])
    assert one_shot == [1]
    with pytest.raises(PovrayError, match="died"):
        pool.render(job, attempts=1)
