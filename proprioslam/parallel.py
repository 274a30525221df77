"""Independent pieces of a map reconstruction on a second core: a forked worker process.

Why a process and not a thread: most of the pipeline is numpy, numba and Python code that
holds the GIL, so threads only overlap inside GEOS. A forked child starts with the parent's
memory (the run's arrays, numba's compiled kernels) at no copying cost, computes one function
and sends its value back through a pipe (pickled). On a 2-core machine this lets, e.g., the
raw map's free space be merged while the contours are matched.

Every result is exactly what calling the function in the parent gives: the same code on the
same inputs, and pickling numpy arrays and shapely geometries (WKB) round-trips them bit for
bit. ``PROPRIOSLAM_WORKERS=1`` (or a platform without ``os.fork``) runs every job in the caller
instead, at the point it is started.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

__all__ = ["Background", "WorkerError", "workers"]

T = TypeVar("T")

_ENV = "PROPRIOSLAM_WORKERS"


class WorkerError(RuntimeError):
    """A worker process ended without sending its result (killed, or out of memory)."""


def workers() -> int:
    """Processes a reconstruction may use: ``$PROPRIOSLAM_WORKERS``, else min(2, CPU count)."""
    value = os.environ.get(_ENV, "").strip()
    if value:
        try:
            n = int(value)
        except ValueError:
            raise ValueError(f"{_ENV} must be a whole number, got {value!r}") from None
        return max(1, n)
    return max(1, min(2, os.cpu_count() or 1))


def _can_fork() -> bool:
    return hasattr(os, "fork") and workers() >= 2


class Background(Generic[T]):
    """``fn(*args, **kwargs)`` computed in a forked child while the caller goes on.

    ``result()`` returns the value (or raises what ``fn`` raised); ``elapsed_s`` is the time the
    work itself took. Start a job only where no other thread of this process is running
    (outside thread pools): a forked child holds only the forking thread.
    """

    def __init__(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> None:
        self.elapsed_s = 0.0
        self._pid = 0
        self._fd = -1
        self._done = False
        self._value: Any = None
        self._error: BaseException | None = None
        if not _can_fork():
            self._run_here(fn, args, kwargs)
            return
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: compute, send, and end without running any cleanup
            os.close(read_fd)
            _child(write_fd, fn, args, kwargs)
        os.close(write_fd)
        self._pid, self._fd = pid, read_fd

    def _run_here(self, fn: Callable[..., T], args: tuple, kwargs: dict) -> None:
        start = time.perf_counter()
        try:
            self._value = fn(*args, **kwargs)
        except Exception as exc:  # raised again by result(), as from a worker
            self._error = exc
        self.elapsed_s = time.perf_counter() - start
        self._done = True

    def result(self) -> T:
        """The function's value; waits for the worker. Raises what the function raised."""
        if not self._done:
            self._collect()
        if self._error is not None:
            raise self._error
        return self._value

    def cancel(self) -> None:
        """Stop a worker whose result is no longer wanted (the caller is failing)."""
        if self._done or not self._pid:
            return
        try:
            os.kill(self._pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.close(self._fd)
        os.waitpid(self._pid, 0)
        self._done, self._error = True, WorkerError("worker cancelled")

    def _collect(self) -> None:
        chunks = []
        with os.fdopen(self._fd, "rb", closefd=True) as pipe:
            while chunk := pipe.read(1 << 20):
                chunks.append(chunk)
        _, status = os.waitpid(self._pid, 0)
        self._done = True
        data = b"".join(chunks)
        if not data:
            how = (
                f"signal {os.WTERMSIG(status)}"
                if os.WIFSIGNALED(status)
                else f"exit code {os.waitstatus_to_exitcode(status)}"
            )
            self._error = WorkerError(f"a worker process ended without a result ({how})")
            return
        ok, value, self.elapsed_s = pickle.loads(data)
        if ok:
            self._value = value
        else:
            self._error = value


def _child(write_fd: int, fn: Callable, args: tuple, kwargs: dict) -> None:
    """Body of a forked worker; never returns."""
    try:
        # Fresh standard streams: a thread of the parent (a progress spinner) may have held the
        # old ones' locks at the fork, and it does not exist here to release them.
        sys.stdout = open(os.dup(1), "w", closefd=True)  # noqa: SIM115
        sys.stderr = open(os.dup(2), "w", closefd=True)  # noqa: SIM115
        start = time.perf_counter()
        try:
            payload = (True, fn(*args, **kwargs), 0.0)
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the caller
            payload = (False, exc, 0.0)
        elapsed = time.perf_counter() - start
        payload = (payload[0], payload[1], elapsed)
        try:
            data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an unpicklable value or exception: say what it was
            data = pickle.dumps((False, WorkerError(f"worker result not sendable: {exc}"), elapsed))
        with os.fdopen(write_fd, "wb", closefd=True) as pipe:
            pipe.write(data)
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(0)
