"""Progress of long computations, and the console the command line reports on.

Two channels, kept apart:

* **Messages** ("grid of 2880 renders, 41.2 s") go through :mod:`logging`, each
  module to its own ``logging.getLogger(__name__)``; a library user configures
  logging as usual, and the command line shows the ``harness`` loggers' INFO
  records on stderr (:func:`console`).
* **Counts of finished work** go through one interface, :class:`Progress`:
  ``start(total, label)`` begins a task of ``total`` units, ``advance(n)``
  counts ``n`` of them done, ``close()`` ends the task.  The function that owns
  a loop starts, advances and closes the task (in a ``finally``); a function
  that only hands work on (``forward`` to ``Backend.map``) passes the object on.
  A :class:`Progress` shows one task at a time: ``start`` while a task is open
  ends that task first.

:data:`NO_PROGRESS` (report nothing) is every function's default;
:class:`TqdmProgress` draws a ``tqdm`` bar; :func:`terminal_progress` gives the
bar only when stderr is a terminal, so logs and captured output stay free of
carriage returns.
"""

from __future__ import annotations

import logging
import sys
import threading
from contextlib import contextmanager
from typing import IO, Iterator, Protocol, runtime_checkable

__all__ = ["NO_PROGRESS", "ConsoleHandler", "NullProgress", "Progress", "TqdmProgress", "console", "terminal_progress"]

#: The logger whose records :func:`console` shows (every module's logger is below it).
ROOT_LOGGER = "harness"


@runtime_checkable
class Progress(Protocol):
    """Counts of finished work units of one task at a time (see the module docstring)."""

    def start(self, total: int | None, label: str) -> None:
        """Begin a task of ``total`` units (None: not known), ending any open one."""

    def advance(self, n: int = 1) -> None:
        """Count ``n`` more units of the open task as done (ignored with no open task)."""

    def close(self) -> None:
        """End the open task (nothing if none is open)."""


class NullProgress:
    """A :class:`Progress` that reports nothing: the default everywhere."""

    def start(self, total: int | None, label: str) -> None:
        pass

    def advance(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __repr__(self) -> str:
        return "NO_PROGRESS"


#: The no-op :class:`Progress`.
NO_PROGRESS = NullProgress()


class TqdmProgress:
    """A :class:`Progress` drawn as a ``tqdm`` bar on ``file`` (default: the current ``sys.stderr``).

    Thread-safe: tasks that run side by side in threads (the successive orders'
    discretisation classes) advance the same bar.  A finished bar is erased
    (``leave=False``); the log messages record what was done.
    """

    def __init__(self, file: IO[str] | None = None, **options):
        self._file = file
        self._options = options
        self._bar = None
        self._lock = threading.Lock()

    def start(self, total: int | None, label: str) -> None:
        from tqdm import tqdm

        with self._lock:
            self._close()
            self._bar = tqdm(total=total, desc=label, file=self._file or sys.stderr,
                             **{"leave": False, "dynamic_ncols": True, **self._options})

    def advance(self, n: int = 1) -> None:
        with self._lock:
            if self._bar is not None and n:
                self._bar.update(n)

    def close(self) -> None:
        with self._lock:
            self._close()

    def _close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __repr__(self) -> str:
        return f"TqdmProgress({'open' if self._bar is not None else 'idle'})"


def terminal_progress(stream: IO[str] | None = None) -> Progress:
    """A :class:`TqdmProgress` when ``stream`` (default ``sys.stderr``) is a terminal, else :data:`NO_PROGRESS`."""
    stream = stream or sys.stderr
    isatty = getattr(stream, "isatty", None)
    return TqdmProgress(stream) if callable(isatty) and isatty() else NO_PROGRESS


class ConsoleHandler(logging.Handler):
    """Writes each record as one line to ``stream`` (default: ``sys.stderr`` at the time of
    writing), through ``tqdm.write`` when tqdm is loaded so that a bar is redrawn below
    the line instead of being broken by it."""

    def __init__(self, stream: IO[str] | None = None, level: int = logging.NOTSET):
        super().__init__(level)
        self.stream = stream

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = self.format(record)
            stream = self.stream or sys.stderr
            tqdm = sys.modules.get("tqdm")
            if tqdm is not None:
                tqdm.tqdm.write(message, file=stream)
            else:
                stream.write(message + "\n")
                stream.flush()
        except Exception:
            self.handleError(record)


@contextmanager
def console(level: int = logging.INFO, stream: IO[str] | None = None) -> Iterator[ConsoleHandler]:
    """Show the ``harness`` loggers' records of ``level`` and above on ``stream`` (default stderr)
    for the duration; warnings and errors are prefixed with their level.

    The handler and the logger's level are removed again on exit, so repeated
    calls (tests calling :func:`harness.cli.main`) do not stack handlers.
    """
    logger = logging.getLogger(ROOT_LOGGER)
    handler = ConsoleHandler(stream, level)
    handler.setFormatter(_ConsoleFormatter())
    previous = logger.level
    logger.addHandler(handler)
    logger.setLevel(min(level, previous) if previous else level)
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        logger.setLevel(previous)


class _ConsoleFormatter(logging.Formatter):
    """The message alone at INFO and below; ``warning: message`` above."""

    def format(self, record: logging.LogRecord) -> str:
        message = super().format(record)
        return message if record.levelno <= logging.INFO else f"{record.levelname.lower()}: {message}"
