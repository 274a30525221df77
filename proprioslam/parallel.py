"""Independent pieces of a map reconstruction on a second core: a forked worker process.

Why a process and not a thread: most of the pipeline is numpy, compiled-kernel and Python code that
holds the GIL, so threads only overlap inside GEOS. A forked child starts with the parent's
memory (the run's arrays, every imported module) at no copying cost, computes one function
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
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

__all__ = ["Background", "Inbox", "WorkerError", "workers"]

T = TypeVar("T")

_ENV = "PROPRIOSLAM_WORKERS"
# this process's ends of the pipes of jobs still running: a new worker closes its copies, so
# that a job's end of file (its caller is done sending) does not wait for an unrelated worker
_PARENT_FDS: set[int] = set()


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


class Inbox:
    """What the caller sends a running job (`Background.send`), in order; ``get`` waits."""

    def __init__(self, fd: int = -1) -> None:
        self._pipe = os.fdopen(fd, "rb", closefd=True) if fd >= 0 else None
        self._queue: list[Any] = []  # the in-process case: everything was sent before the run

    def close(self) -> None:
        """Stop listening: a caller still sending gets a broken pipe instead of waiting."""
        if self._pipe is not None:
            self._pipe.close()

    def get(self) -> Any:
        """The next object sent; raises EOFError when the caller sends nothing more."""
        if self._pipe is None:
            if not self._queue:
                raise EOFError("nothing more was sent to this job")
            return self._queue.pop(0)
        return pickle.load(self._pipe)


class Background(Generic[T]):
    """``fn(*args, **kwargs)`` computed in a forked child while the caller goes on.

    ``result()`` returns the value (or raises what ``fn`` raised); ``elapsed_s`` is the time the
    work itself took. Start a job only where no other thread of this process is running
    (outside thread pools): a forked child holds only the forking thread.

    With ``inbox=True`` the function also gets ``inbox=`` (an `Inbox`): inputs that are not
    ready when the job starts are sent later with ``send``, and the job waits for them where
    it needs them. In-process (one worker), such a job runs at ``result()``, after every send.
    """

    def __init__(
        self, fn: Callable[..., T], *args: Any, inbox: bool = False, **kwargs: Any
    ) -> None:
        self.elapsed_s = 0.0
        self._pid = 0
        self._fd = -1
        self._send_pipe = None
        self._done = False
        self._value: Any = None
        self._error: BaseException | None = None
        self._inbox = Inbox() if inbox else None
        if not _can_fork():
            if inbox:  # waits for what will be sent
                self._deferred = (fn, args, kwargs)
            else:
                self._run_here(fn, args, kwargs)
            return
        read_fd, write_fd = os.pipe()
        if inbox:
            in_read, in_write = os.pipe()
        parent = os.getpid()
        pid = _fork()
        if pid == 0:  # the child: compute, send, and end without running any cleanup
            try:
                os.close(read_fd)
                for fd in _PARENT_FDS:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
                if inbox:
                    os.close(in_write)
                    kwargs = {**kwargs, "inbox": Inbox(in_read)}
                _child(write_fd, fn, args, kwargs, parent)
            finally:
                os._exit(1)  # never back into the caller's code
        os.close(write_fd)
        if inbox:
            os.close(in_read)
            self._send_pipe = os.fdopen(in_write, "wb", closefd=True)
            _PARENT_FDS.add(in_write)
        self._pid, self._fd = pid, read_fd
        _PARENT_FDS.add(read_fd)

    def send(self, obj: Any) -> None:
        """Give a job started with ``inbox=True`` its next input."""
        if self._inbox is None:
            raise ValueError("this job was started without an inbox")
        if self._send_pipe is None:
            if not self._done:
                self._inbox._queue.append(obj)
            return
        try:
            pickle.dump(obj, self._send_pipe, protocol=pickle.HIGHEST_PROTOCOL)
            self._send_pipe.flush()
        except BrokenPipeError:
            pass  # the job has ended (it failed, or needed no more): result() says which

    def _close_inbox(self) -> None:
        if self._send_pipe is not None:
            _PARENT_FDS.discard(self._send_pipe.fileno())
            try:
                self._send_pipe.close()
            except BrokenPipeError:
                pass
            self._send_pipe = None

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
        if not self._done and self._pid == 0:  # in-process, with an inbox
            fn, args, kwargs = self._deferred
            self._run_here(fn, args, {**kwargs, "inbox": self._inbox})
        if not self._done:
            self._close_inbox()  # the job gets EOFError if it waits for more
            self._collect()
        if self._error is not None:
            raise self._error
        return self._value

    def cancel(self) -> None:
        """Stop a worker whose result is no longer wanted (the caller is failing)."""
        if self._done:
            return
        if self._pid:
            try:
                os.kill(self._pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._close_inbox()
            _PARENT_FDS.discard(self._fd)
            os.close(self._fd)
            os.waitpid(self._pid, 0)
        self._done, self._error = True, WorkerError("worker cancelled")

    def _collect(self) -> None:
        _PARENT_FDS.discard(self._fd)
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


def _fork() -> int:
    """``os.fork()`` with a Ctrl-C that arrives during it held until it has returned.

    Why: the fork runs Python code of its own (the ``os.register_at_fork`` handlers: logging
    takes its module lock before the fork and releases it after). A KeyboardInterrupt raised
    in one of them is swallowed ("Exception ignored") and can leave that lock taken, after
    which the next thread to log, or to import a module that makes a logger (the PNG writer
    importing PIL), waits forever: an interrupted `map` hung instead of exiting. The parent
    gets the interrupt at the fork's return instead; the child leaves Ctrl-C to its parent.
    """
    held: list[int] = []
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.getsignal(signal.SIGINT)
        if previous is not None:  # None: a handler not set from Python; leave it alone
            signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        pid = os.fork()
    except BaseException:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        raise
    if pid == 0:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        return 0
    if previous is not None:
        signal.signal(signal.SIGINT, previous)
        if held:
            signal.raise_signal(signal.SIGINT)  # now, to the handler it was meant for
    return pid


def _die_with(parent: int) -> None:
    """End this worker when its parent ends (Linux: the parent-death signal), and leave
    Ctrl-C to the parent: an interrupted `map` then leaves no worker behind."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent ended before the signal was set
        os._exit(1)


def _child(write_fd: int, fn: Callable, args: tuple, kwargs: dict, parent: int) -> None:
    """Body of a forked worker; never returns."""
    try:
        _die_with(parent)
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
        if isinstance(kwargs.get("inbox"), Inbox):
            kwargs["inbox"].close()  # a caller blocked in send() must not wait for us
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
