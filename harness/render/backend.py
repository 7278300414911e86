"""Where per-item work runs: in this process, on a local Dask cluster, or on a remote one.

One way in, :func:`get_backend`, returns a context manager with
``map(fn, items) -> list``: results in the order of ``items``; the first task
that fails raises :class:`TaskError`, which names the item and keeps the
original exception as ``error`` (and ``__cause__``).  The work can be anything
that takes one picklable item, a batch render (``harness.render.forward``) or a
per-leaf fit alike.

Which backend ``get_backend(scheduler, workers, tasks=...)`` picks:

1. ``scheduler="tcp://host:8786"``, or else the environment variable
   ``POVLEAF_SCHEDULER``: a :class:`distributed.Client` connected to that
   running Dask scheduler.  The cluster stays up when the backend closes.
2. Otherwise, when the job's tasks all run at once on ``RENDERS_PER_WORKER *
   workers`` threads: in process, a thread pool of that size (serial for one
   task).  A LocalCluster's start and stop (1.5-3 s on a 2-core machine)
   would cost more than such a job, and there is nothing to reschedule.
3. Inside a task on a Dask worker (a per-leaf fit that calls ``forward``): in
   process and serial, whatever the job; the worker's threads are the parallelism.
4. Otherwise a :class:`distributed.LocalCluster` started for this backend and
   closed with it: ``workers`` worker processes (default: the CPUs), each with
   ``RENDERS_PER_WORKER`` threads.  Processes rather than threads so that a
   worker that dies (out of memory, killed) is restarted by its nanny and its
   tasks are rescheduled on the others, as they would be on a remote cluster.

Threads per worker: the POV-Ray work happens in a subprocess, so the GIL is not
in the way, and POV-Ray 3.7 spends about 0.6 s of each run waiting in its own
threads (0.01 s of CPU for an empty scene) besides about 0.4 ms of CPU per tile,
so a core runs more than one render at a time to good effect.  On 2 cores,
10,000 sets of distinct g on 2 workers ran at 1,856, 2,132 and 2,850 sets/s
with 1, 2 and 3 threads per worker, and 4 were no better than 3
(``python benchmarks/scaling.py --sweep 1000,2000 --threads 1,2,3,4``).

Every Dask worker must be able to run POV-Ray 3.7: on entry each connected
worker runs :func:`harness.render.povray.povray_version`, and a worker without it fails
the start with :class:`WorkerSetupError` (a :class:`harness.render.povray.PovrayError`)
naming the worker and ``harness.render.povray.INSTALL_HINT``.  A worker that joins a
remote cluster later is not checked; its renders fail with the same hint, and
the :class:`TaskError` names the worker.  Workers of a remote
cluster also need this package installed (same version: cache keys include the
scene files' hashes and the POV-Ray version, computed where the render runs).

The render cache is read and written by the workers.  On a LocalCluster they
share this machine's filesystem.  On a remote cluster give every worker the
same shared path (``--cache`` / ``$POVLEAF_CACHE`` on a shared filesystem);
without one each worker caches on its own disk, and results still come back
by value (tasks return arrays), so only the re-use across runs is lost.
"""

from __future__ import annotations

import functools
import os
import reprlib
import sys
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import Any, Callable, Sequence

from harness.progress import NO_PROGRESS, Progress
from harness.render import povray, server

__all__ = [
    "Backend",
    "CONNECT_TIMEOUT_S",
    "DaskBackend",
    "InProcessBackend",
    "RENDERS_PER_WORKER",
    "SCHEDULER_ENV",
    "TaskError",
    "WORKER_UNSET_ENVIRON",
    "WORKER_WAIT_S",
    "WorkerSetupError",
    "connect",
    "get_backend",
    "local_cluster",
    "map_renders",
]

#: Environment variable naming a Dask scheduler to connect to, e.g. tcp://10.0.0.5:8786.
SCHEDULER_ENV = "POVLEAF_SCHEDULER"
#: POV-Ray renders at once per worker (threads per Dask worker); see the module docstring.
RENDERS_PER_WORKER = 3
#: Seconds to wait for a remote scheduler to have at least one worker.
WORKER_WAIT_S = 60.0
#: Seconds to wait for a connection to a remote scheduler.
CONNECT_TIMEOUT_S = 30.0

class TaskError(RuntimeError):
    """A task of :meth:`Backend.map` failed; ``error`` is the task's own exception."""

    def __init__(self, label: str, error: BaseException):
        super().__init__(f"{label} failed: {type(error).__name__}: {error}")
        self.label = label
        self.error = error


class WorkerSetupError(povray.PovrayError):
    """Dask workers cannot be started or reached, or cannot run POV-Ray."""


class Backend:
    """Runs ``fn`` over items; use as a context manager, or call :meth:`close`."""

    kind = "abstract"

    def map(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        *,
        labels: Sequence[str] | None = None,
        progress: Progress = NO_PROGRESS,
    ) -> list:
        """``[fn(item) for item in items]``, run where this backend runs things.

        ``labels[i]`` names item i in a :class:`TaskError` (default: its index
        and a short repr); ``progress.advance()`` is called as each task finishes (the
        caller starts and closes the task, :mod:`harness.progress`).
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release what the backend started (nothing for an in-process one)."""

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class InProcessBackend(Backend):
    """A thread pool in this process (serial when there is one slot or one item).

    Its tasks' POV-Ray renders go where :func:`harness.render.povray.render` sends
    them: by default long-lived processes (:func:`harness.render.server.default_pool`,
    the same pixels without a 0.7 s start per render).  ``serve=False`` makes
    them one-shot, ``serve=True`` served whatever ``$POVLEAF_RENDER_SERVER`` says.
    """

    kind = "in-process"

    def __init__(self, slots: int = 1, *, serve: bool | None = None):
        self.slots = max(1, int(slots))
        # shared by every map() call: concurrent maps (the successive orders run one per
        # discretisation class) still run at most ``slots`` tasks at once
        self._running = threading.BoundedSemaphore(self.slots)
        self.serve = serve

    def __repr__(self) -> str:
        return f"InProcessBackend(slots={self.slots})"

    def map(self, fn, items, *, labels=None, progress=NO_PROGRESS) -> list:
        items = list(items)
        labels = _labels(items, labels)
        if self.serve is not None:
            fn = functools.partial(_routed, server.default_pool() if self.serve else server.ONE_SHOT, fn)
        if self.slots == 1 or len(items) <= 1:
            return self._serial(fn, items, labels, progress)
        return self._threaded(fn, items, labels, progress)

    @staticmethod
    def _serial(fn, items, labels, progress) -> list:
        results = []
        for item, label in zip(items, labels):
            try:
                results.append(fn(item))
            except Exception as err:
                raise TaskError(label, err) from err
            progress.advance()
        return results

    def _threaded(self, fn, items, labels, progress) -> list:
        results: list = [None] * len(items)

        def run(item):
            with self._running:
                return fn(item)

        with ThreadPoolExecutor(max_workers=min(self.slots, len(items))) as pool:
            futures = {pool.submit(run, item): i for i, item in enumerate(items)}
            try:
                for future in as_completed(futures):
                    i = futures[future]
                    try:
                        results[i] = future.result()
                    except Exception as err:
                        for other in futures:
                            other.cancel()  # those not started yet
                        raise TaskError(labels[i], err) from err
                    progress.advance()
            except KeyboardInterrupt:
                # stop at once: drop queued renders and end the running ones (their
                # results were never cached, so a rerun renders them again)
                for other in futures:
                    other.cancel()
                povray.cancel_running()
                raise
        return results


class DaskBackend(Backend):
    """A :class:`distributed.Client`, on a cluster it started (and closes) or an existing one."""

    def __init__(self, client, cluster=None):
        self.client = client
        self.cluster = cluster
        self.kind = "local-cluster" if cluster is not None else "scheduler"

    def __repr__(self) -> str:
        return f"DaskBackend({self.kind}, {self.client.scheduler.address}, workers={len(self.workers())})"

    def workers(self) -> list[str]:
        """Addresses of the workers connected now."""
        return sorted(self.client.scheduler_info(n_workers=-1)["workers"])

    def map(self, fn, items, *, labels=None, progress=NO_PROGRESS) -> list:
        from distributed import as_completed as dask_completed

        items = list(items)
        labels = _labels(items, labels)
        if not items:
            return []
        token = uuid.uuid4().hex[:12]
        name = getattr(getattr(fn, "func", fn), "__name__", "task")
        keys = [f"{name}-{token}-{i}" for i in range(len(items))]
        futures = self.client.map(functools.partial(_on_worker, fn), items, key=keys, pure=False)
        index = {future.key: i for i, future in enumerate(futures)}
        try:
            for future in dask_completed(futures):
                if future.status == "error":
                    error = future.exception()
                    where = getattr(error, "povleaf_worker", None)
                    label = labels[index[future.key]] + (f" on worker {where}" if where else "")
                    raise TaskError(label, error) from error
                progress.advance()
            return self.client.gather(futures)
        finally:
            self.client.cancel(futures)

    def check_workers(self) -> None:
        """Every connected worker must run POV-Ray 3.7; raise naming those that cannot."""
        outcomes = self.client.run(_worker_povray_check, on_error="return")
        failed = {addr: out for addr, out in outcomes.items() if isinstance(out, BaseException)}
        if failed:
            lines = "; ".join(f"worker {addr}: {type(err).__name__}: {err}" for addr, err in sorted(failed.items()))
            raise WorkerSetupError(
                f"{len(failed)} of {len(outcomes)} Dask worker(s) cannot run POV-Ray: {lines}. "
                f"Every worker needs POV-Ray 3.7 ({povray.INSTALL_HINT})"
            )

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _routed(route, fn: Callable[[Any], Any], item: Any) -> Any:
    """``fn(item)`` with its POV-Ray renders sent to ``route`` (a server pool or one-shot)."""
    with server.serving(route):
        return fn(item)


def map_renders(backend: Backend, fn, items, *, labels=None, progress: Progress = NO_PROGRESS) -> list:
    """``backend.map`` of renders: a failed POV-Ray render stays a
    :class:`harness.render.povray.PovrayError` (naming the render), other failures a TaskError."""
    try:
        return backend.map(fn, items, labels=labels, progress=progress)
    except TaskError as err:
        if isinstance(err.error, povray.PovrayError):
            raise povray.PovrayError(str(err)) from err
        raise


#: Variables of Dask's default worker environment that a LocalCluster's workers do not get
#: (:func:`local_cluster`); one set in this process's environment is still inherited.
WORKER_UNSET_ENVIRON = ("MALLOC_TRIM_THRESHOLD_",)


def get_backend(
    scheduler: str | None = None,
    workers: int | None = None,
    *,
    tasks: int | None = None,
    env: dict[str, str] | None = None,
    threads: int = RENDERS_PER_WORKER,
    cluster: bool = True,
) -> Backend:
    """The backend for a job; see the module docstring for the rules.

    Parameters
    ----------
    scheduler : address of a running Dask scheduler; default ``$POVLEAF_SCHEDULER``.
        ``"local"`` forces a LocalCluster, ``"in-process"`` forces this process.
    workers : local worker processes (or in-process slots / RENDERS_PER_WORKER);
        default the number of CPUs.  Ignored for a remote scheduler.
    tasks : how many tasks the job has, if known: small jobs run in process.
    env : extra environment variables for LocalCluster workers.
    threads : tasks at once per worker (and in-process slots per worker): the default
        suits renders, which wait on POV-Ray; CPU-bound Python tasks (a per-leaf
        fit) want 1.
    cluster : with no scheduler named (argument or ``$POVLEAF_SCHEDULER``), whether a
        job too big for the in-process slots starts a LocalCluster; False keeps every
        such job in this process (many short rounds of renders, a few small images).
    """
    scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    slots = threads * workers
    if _inside_worker():
        return InProcessBackend(1)  # a task of a Dask job: its worker's threads are the parallelism
    if scheduler == "in-process" or (scheduler is None and (not cluster or (tasks is not None and tasks <= slots))):
        return InProcessBackend(slots)
    if scheduler in (None, "local"):
        return local_cluster(workers, threads=threads, env=env)
    return connect(scheduler)


def local_cluster(workers: int, *, threads: int = RENDERS_PER_WORKER, env: dict[str, str] | None = None) -> DaskBackend:
    """Start a LocalCluster of ``workers`` processes with ``threads`` each; check POV-Ray on each.

    The workers keep glibc's own malloc thresholds.  Dask's default worker environment sets
    ``MALLOC_TRIM_THRESHOLD_`` (:data:`WORKER_UNSET_ENVIRON`) to 64 KiB, and setting it also
    switches off glibc's dynamic mmap threshold (mallopt(3)), so every array over 128 KiB (a
    fit's Jacobian) is mapped, zeroed page by page and unmapped again.  Measured on one ANGERS
    leaf's closed loop in one process (an03r0085): 15.4 s without the variable, 37.5 s with it
    (19.7 s of that in the kernel).
    """
    import dask
    from distributed import Client, LocalCluster

    unset = {f"distributed.nanny.pre-spawn-environ.{name}": None for name in WORKER_UNSET_ENVIRON}
    try:
        with dask.config.set(unset):  # None: the nanny leaves the variable out of the worker's environment
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=threads,
                processes=True,
                dashboard_address="127.0.0.1:0",  # any free port: never clash with another cluster on 8787
                env=dict(env or {}),
            )
    except RuntimeError as err:
        raise WorkerSetupError(
            f"could not start a local Dask cluster of {workers} worker(s): {err}.  Its worker processes "
            "are spawned and import the main module, so a script must keep its work under "
            "`if __name__ == '__main__':`; or run in this process with scheduler='in-process'"
        ) from err
    return _checked(DaskBackend(Client(cluster), cluster), workers)


def connect(address: str, *, wait_s: float = WORKER_WAIT_S, timeout_s: float = CONNECT_TIMEOUT_S) -> DaskBackend:
    """Connect to the Dask scheduler at ``address``; check POV-Ray on its workers."""
    from distributed import Client

    try:
        client = Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as err:
        raise WorkerSetupError(f"cannot connect to Dask scheduler {address}: {err}") from err
    return _checked(DaskBackend(client), 1, wait_s)


def _checked(backend: DaskBackend, workers: int, wait_s: float = WORKER_WAIT_S) -> DaskBackend:
    """Wait for ``workers`` workers and run the POV-Ray check; close the backend on failure."""
    try:
        try:
            backend.client.wait_for_workers(workers, timeout=wait_s)
        except TimeoutError as err:
            raise WorkerSetupError(
                f"Dask scheduler {backend.client.scheduler.address} has fewer than {workers} worker(s) "
                f"after {wait_s:g} s; start workers with: dask worker {backend.client.scheduler.address}"
            ) from err
        backend.check_workers()
    except BaseException:
        backend.close()
        raise
    return backend


def _inside_worker() -> bool:
    """Whether this code runs in a task on a Dask worker."""
    if "distributed" not in sys.modules:
        return False
    from distributed import get_worker

    try:
        get_worker()
    except ValueError:
        return False
    return True


def _on_worker(fn: Callable[[Any], Any], item: Any) -> Any:
    """``fn(item)`` on a Dask worker; an exception leaves with the worker's address attached."""
    try:
        return fn(item)
    except Exception as err:
        from distributed import get_worker

        err.povleaf_worker = get_worker().address
        raise


def _worker_povray_check() -> str:
    """Run on each worker: the POV-Ray version, or the PovrayError that says how to install it."""
    return povray.povray_version()


def _labels(items: Sequence[Any], labels: Sequence[str] | None) -> list[str]:
    """The given labels (one per item), or 'item i (repr)'."""
    if labels is None:
        return [f"item {i} ({reprlib.repr(item)})" for i, item in enumerate(items)]
    if len(labels) != len(items):
        raise ValueError(f"{len(labels)} labels for {len(items)} items")
    return list(labels)
