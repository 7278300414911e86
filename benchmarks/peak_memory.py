"""Peak resident memory of a benchmark: this process plus its child process trees.

A thread samples ``psutil`` every 20 ms; the sum over this process, its POV-Ray
children and Dask worker processes is the figure the benchmarks print as
"peak RSS".  Sampling misses peaks shorter than the interval.
"""

from __future__ import annotations

import threading

import psutil


class PeakMemory:
    """Peak summed RSS of this process and of chosen child process trees, sampled in a thread."""

    def __init__(self, roots: list[int] | None = None, exclude: list[int] = (), interval_s: float = 0.02):
        self.roots, self.exclude, self.interval_s = roots, exclude, interval_s
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "PeakMemory":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self.sample())
            self._stop.wait(self.interval_s)

    def sample(self) -> int:
        """RSS of this process plus its tracked descendants, bytes."""
        me = psutil.Process()
        total = me.memory_info().rss
        for proc in self._tracked(me):
            try:
                total += proc.memory_info().rss
            except psutil.Error:
                pass  # ended between listing and reading
        return total

    def _tracked(self, me: psutil.Process) -> list[psutil.Process]:
        """Descendants under ``roots`` (worker pids), or, when roots is None, all but the ``exclude`` trees."""
        if self.roots is not None:
            return [p for pid in self.roots for p in _tree(pid)]
        excluded = {p.pid for pid in self.exclude for p in _tree(pid)}
        try:
            return [p for p in me.children(recursive=True) if p.pid not in excluded]
        except psutil.Error:
            return []

    @property
    def peak_mib(self) -> float:
        return self.peak / 2**20


def _tree(pid: int) -> list[psutil.Process]:
    """A process and its descendants (empty if it has ended)."""
    try:
        proc = psutil.Process(pid)
        return [proc, *proc.children(recursive=True)]
    except psutil.Error:
        return []
