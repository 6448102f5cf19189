"""Run a stage in a child process of its own, so that a cancel or a time limit stops it
even inside a C call (an OpenCV fill, an onnxruntime session), which no exception raised
into a thread can interrupt.

The child is forked from the task's process: it inherits the stage outputs already loaded
there (copy on write) and opens its own database connections (``api.db.get_engine`` keeps
one engine per process). Its return value or its exception comes back pickled through a
pipe. The parent waits on that pipe, and kills the child (SIGKILL) the moment ``stop`` is
set or ``limit_s`` has passed; the child also dies with its parent (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import ctypes
import os
import pickle
import select
import signal
import threading
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

PR_SET_PDEATHSIG = 1


class Stopped(Exception):
    """The child was killed because ``stop`` was set."""


class StageTimeout(Exception):
    """The child was killed because it ran past its time limit."""

    def __init__(self, limit_s: float):
        super().__init__(f"ran past its time limit of {limit_s:g} s")
        self.limit_s = limit_s


class ChildDied(RuntimeError):
    """The child ended without an answer (killed from outside, or out of memory)."""


def _child(fn: Callable[[], object], write_fd: int) -> None:
    try:
        for name in ("SIGTERM", "SIGINT", "SIGQUIT", "SIGUSR1"):
            signal.signal(getattr(signal, name), signal.SIG_DFL)
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        answer: tuple[str, object] = ("value", fn())
    except BaseException as error:  # noqa: BLE001 - every failure goes back to the parent
        answer = ("error", error)
    try:
        data = pickle.dumps(answer)
    except Exception:  # noqa: BLE001 - an unpicklable value or exception
        kind, value = answer
        data = pickle.dumps(("error", RuntimeError(f"{type(value).__name__}: {value}")))
    with os.fdopen(write_fd, "wb") as pipe:
        pipe.write(data)


def run_isolated(
    fn: Callable[[], T],
    stop: threading.Event,
    limit_s: float | None = None,
    poll_s: float = 0.1,
) -> T:
    """``fn()`` in a forked child: its value, or its exception raised here; :class:`Stopped`
    or :class:`StageTimeout` once the child has been killed for ``stop`` or ``limit_s``."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        os.close(read_fd)
        try:
            _child(fn, write_fd)
        finally:
            os._exit(0)
    os.close(write_fd)
    started = time.monotonic()
    chunks: list[bytes] = []
    reaped = False
    try:
        while True:
            ready, _, _ = select.select([read_fd], [], [], poll_s)
            if ready:
                data = os.read(read_fd, 1 << 20)
                if not data:
                    break  # the child closed its end: it is done
                chunks.append(data)
                continue
            if stop.is_set():
                raise Stopped()
            if limit_s is not None and time.monotonic() - started > limit_s:
                raise StageTimeout(limit_s)
        _, status = os.waitpid(pid, 0)
        reaped = True
    finally:
        os.close(read_fd)
        if not reaped:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)
    if not chunks:
        how = (
            f"signal {-os.waitstatus_to_exitcode(status)}"
            if os.WIFSIGNALED(status)
            else "no answer"
        )
        raise ChildDied(f"the stage's process ended without a result ({how})")
    kind, value = pickle.loads(b"".join(chunks))
    if kind == "error":
        raise value
    return value
