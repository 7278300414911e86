"""harness.render.backend on a real 2-worker Dask LocalCluster, with real POV-Ray renders.

Same results, cache keys and tables as in process; a worker killed in the middle
of a render is replaced and the job completes unchanged; a worker without
POV-Ray stops the start with a message that says how to install it.
"""

import json
import os
import threading
import time

import numpy as np
import psutil
import pytest

from harness.render.backend import (
    WORKER_UNSET_ENVIRON,
    InProcessBackend,
    connect,
    TaskError,
    WorkerSetupError,
    get_backend,
    local_cluster,
)
from harness.render.cache import RenderCache
from harness.cli import main
from harness.render.forward import TILES_PER_RENDER, _chunks, forward
from harness.model.params import LeafParams
from harness.render.povray import INSTALL_HINT, PovrayError

# Every test here uses a LocalCluster of worker processes, several start one of their own.
pytestmark = [pytest.mark.requires_povray, pytest.mark.slow]

#: Every g distinct: one set per tile, so 2,100 sets make several renders (harness.render.forward._chunks).
SETS = TILES_PER_RENDER + 100
RENDERS = len(_chunks(SETS))


def _params(n: int = SETS) -> LeafParams:
    rng = np.random.default_rng(6)
    tau = 10 ** rng.uniform(np.log10(0.05), 1.0, n)
    omega = rng.uniform(0.0, 1.0, n)
    g = np.linspace(-0.9, 0.9, n)
    return LeafParams(tau * (1 - omega), tau * omega, rng.permutation(g))


def _children() -> set[int]:
    return {p.pid for p in psutil.Process().children(recursive=True)}


@pytest.fixture(scope="module")
def cluster():
    """A 2-worker LocalCluster, closed at the end; its worker processes must be gone then."""
    backend = local_cluster(2)
    pids = set(backend.client.run(os.getpid).values())
    yield backend
    pids |= set(backend.client.run(os.getpid).values())  # including restarted workers
    backend.close()
    _gone, alive = psutil.wait_procs([psutil.Process(p) for p in pids if psutil.pid_exists(p)], timeout=10)
    assert not alive, f"worker processes left running: {alive}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The 2,100 sets rendered in this process."""
    result = forward(_params(), cache=RenderCache(tmp_path_factory.mktemp("ref")), backend=InProcessBackend(4))
    assert len(result.renders) == RENDERS > 1
    return result


def _same(a, b) -> None:
    assert np.array_equal(a.reflectance, b.reflectance)
    assert np.array_equal(a.transmittance, b.transmittance)
    assert [r.cache_key for r in a.renders] == [r.cache_key for r in b.renders]
    assert [r.sets for r in a.renders] == [r.sets for r in b.renders]


def test_cluster_forward_equals_in_process_to_the_bit(cluster, reference, tmp_path):
    from distributed import get_task_stream

    with get_task_stream(cluster.client) as stream:
        result = forward(_params(), cache=RenderCache(tmp_path), backend=cluster)
    _same(result, reference)
    assert not any(r.cached for r in result.renders)
    # The renders really ran on the cluster's workers, one task each.
    ran_on = [task["worker"] for task in stream.data if task["key"].startswith("_render_tiles-")]
    assert len(ran_on) == RENDERS and set(ran_on) <= set(cluster.workers())
    # The workers wrote the cache this process reads: a second call is served from it.
    again = forward(_params(), cache=RenderCache(tmp_path), backend=InProcessBackend(2))
    assert all(r.cached for r in again.renders)
    _same(again, reference)


def test_cli_table_and_manifest_identical_on_cluster_and_in_process(cluster, tmp_path, monkeypatch):
    monkeypatch.delenv("POVLEAF_SCHEDULER", raising=False)
    params = tmp_path / "leaves.csv"
    params.write_text("sigma_a,sigma_s,g\n1,2,0\n0.5,1,0.5\n0.2,3,0\n")
    outputs = {}
    for name, extra in (("local", ["--workers", "1"]), ("cluster", ["--scheduler", cluster.client.scheduler.address])):
        results = tmp_path / name
        argv = ["forward", str(params), "--results", str(results), "--cache", str(tmp_path / f"cache-{name}"), *extra]
        assert main(argv) == 0
        manifest = json.loads((results / "leaves" / "manifest.json").read_text())
        for key in ("command", "rerun"):
            manifest.pop(key)
        assert all("wall_s" not in record for record in manifest["renders"])  # run-specific: run.json
        cached = sorted(p.name for p in (tmp_path / f"cache-{name}").rglob("*.npz"))
        outputs[name] = ((results / "leaves" / "rt.csv").read_bytes(), manifest, cached)
    assert outputs["local"][0] == outputs["cluster"][0]
    assert outputs["local"][1] == outputs["cluster"][1]
    assert outputs["local"][2] == outputs["cluster"][2] and len(outputs["local"][2]) == 1


def test_worker_killed_mid_render_is_replaced_and_results_are_complete(cluster, reference, tmp_path):
    before = dict(cluster.client.run(os.getpid))
    outcome = {}

    def run():
        try:
            outcome["result"] = forward(_params(), cache=RenderCache(tmp_path), backend=cluster)
        except BaseException as err:  # reported by the assertions below
            outcome["error"] = err

    job = threading.Thread(target=run)
    job.start()
    victim, render = _wait_for_render_on(before.values())
    os.kill(victim, 9)  # SIGKILL the worker while its POV-Ray child renders
    job.join(timeout=120)
    assert not job.is_alive(), "forward did not finish after a worker was killed"
    assert "error" not in outcome, outcome.get("error")
    _same(outcome["result"], reference)
    assert not any(r.cached for r in outcome["result"].renders)
    cluster.client.wait_for_workers(2, timeout=60)
    after = dict(cluster.client.run(os.getpid))
    assert victim not in after.values() and len(after) == 2  # the nanny started a new worker
    psutil.wait_procs([render], timeout=30)  # the orphaned render ends by itself


def _wait_for_render_on(worker_pids, timeout_s: float = 60.0) -> tuple[int, psutil.Process]:
    """The first worker seen with a POV-Ray child, and that child."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for pid in worker_pids:
            for child in psutil.Process(pid).children(recursive=True):
                try:
                    if "povray" in child.name():
                        return pid, child
                except psutil.NoSuchProcess:
                    continue
        time.sleep(0.01)
    raise AssertionError("no POV-Ray render started on a worker")


def test_workers_without_povray_fail_the_start_naming_worker_and_install(cluster):
    before = _children()
    with pytest.raises(WorkerSetupError) as caught:
        local_cluster(2, env={"POVRAY": "/nonexistent/povray"})
    message = str(caught.value)
    assert isinstance(caught.value, PovrayError)  # so the command line prints it as an error
    assert "2 of 2 Dask worker(s) cannot run POV-Ray" in message
    assert message.count("worker tcp://127.0.0.1:") == 2
    assert "'/nonexistent/povray' not found" in message
    assert INSTALL_HINT in message
    deadline = time.monotonic() + 10
    while _children() - before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _children() - before, "the failed cluster left processes behind"


def _worker_environ() -> dict[str, str | None]:
    return {name: os.environ.get(name) for name in WORKER_UNSET_ENVIRON + ("OPENBLAS_NUM_THREADS",)}


def test_workers_keep_glibc_malloc_thresholds_and_one_blas_thread(monkeypatch):
    # Dask's default MALLOC_TRIM_THRESHOLD_ made a leaf's loop 2.4 x slower (local_cluster);
    # the rest of Dask's worker environment (one BLAS thread) stays.  A nanny writes its
    # variables into this process's environment too, where the next cluster would inherit them.
    for name in WORKER_UNSET_ENVIRON:
        monkeypatch.delenv(name, raising=False)
    with local_cluster(2) as backend:
        seen = backend.client.run(_worker_environ)
    assert len(seen) == 2
    for environ in seen.values():
        assert all(environ[name] is None for name in WORKER_UNSET_ENVIRON), environ
        assert environ["OPENBLAS_NUM_THREADS"] == "1"
    assert not any(name in os.environ for name in WORKER_UNSET_ENVIRON)


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three is not allowed")
    return x * x


def test_map_keeps_order_and_names_the_failing_item(cluster):
    items = list(range(8))
    for backend in (cluster, InProcessBackend(3), InProcessBackend(1)):
        assert backend.map(_fail_on_three, [0, 1, 2, 4]) == [0, 1, 4, 16]
        with pytest.raises(TaskError, match=r"leaf 3( on worker tcp://\S+)? failed: ValueError: three is not") as caught:
            backend.map(_fail_on_three, items, labels=[f"leaf {i}" for i in items])
        assert isinstance(caught.value.error, ValueError)
        assert (" on worker tcp://127.0.0.1:" in str(caught.value)) == (backend is cluster)


def _backend_kind_for_a_big_job(_item) -> str:
    with get_backend(tasks=1000) as backend:
        return backend.kind


def test_small_jobs_run_in_process_and_an_address_connects(cluster, monkeypatch):
    monkeypatch.delenv("POVLEAF_SCHEDULER", raising=False)
    assert cluster.map(_backend_kind_for_a_big_job, [0]) == ["in-process"]  # never a cluster in a task
    with get_backend(workers=2, tasks=6) as backend:
        assert backend.kind == "in-process"  # 6 renders at once on 2 workers x 3
    with get_backend(workers=1, tasks=4) as started:
        assert started.kind == "local-cluster" and len(started.workers()) == 1
    assert started.client.status == "closed"
    monkeypatch.setenv("POVLEAF_SCHEDULER", cluster.client.scheduler.address)
    with get_backend(tasks=1) as backend:
        assert backend.kind == "scheduler"
        assert backend.workers() == cluster.workers()
    assert cluster.client.status == "running"  # closing a connection leaves the cluster up
    with pytest.raises(WorkerSetupError, match="cannot connect to Dask scheduler tcp://127.0.0.1:9"):
        connect("tcp://127.0.0.1:9", timeout_s=2)
