"""Run a stage in a child process of its own, so that a cancel or a time limit stops it
even inside a C call (an OpenCV fill, an onnxruntime session), which no exception raised
into a thread can interrupt.

The child is forked from the task's process and inherits what is loaded there (copy on
write). It touches neither the database nor the broker: its progress reports, and then its
return value or its exception, come back to the parent as pickled frames through a pipe,
and the parent records the progress. The parent kills the child (SIGKILL) the moment
``stop`` is set, ``limit_s`` has passed or recording the progress raises (a cancel seen
there); the child also dies with its parent (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import os
import select
import signal
import threading
import time
from collections.abc import Callable
from typing import TypeVar

from pipeline.parallel import die_with_parent, read_frames, send_frame

T = TypeVar("T")


class Stopped(Exception):
    """The child was killed because ``stop`` was set."""


class StageTimeout(Exception):
    """The child was killed because it ran past its time limit."""

    def __init__(self, limit_s: float):
        super().__init__(f"ran past its time limit of {limit_s:g} s")
        self.limit_s = limit_s


class ChildDied(RuntimeError):
    """The child ended without an answer (killed from outside, or out of memory)."""


def _child(work: Callable[[Callable[..., None]], object], write_fd: int) -> None:
    with os.fdopen(write_fd, "wb") as pipe:
        try:
            for name in ("SIGTERM", "SIGINT", "SIGQUIT", "SIGUSR1"):
                signal.signal(getattr(signal, name), signal.SIG_DFL)
            die_with_parent()
            answer: tuple[str, object] = (
                "value",
                work(lambda *args: send_frame(pipe, ("progress", args))),
            )
        except BaseException as error:  # noqa: BLE001 - every failure goes back to the parent
            answer = ("error", error)
        try:
            send_frame(pipe, answer)
        except Exception:  # noqa: BLE001 - an unpicklable value or exception
            kind, value = answer
            send_frame(pipe, ("error", RuntimeError(f"{type(value).__name__}: {value}")))


def run_isolated(
    work: Callable[[Callable[..., None]], T],
    stop: threading.Event,
    limit_s: float | None = None,
    on_progress: Callable[..., None] | None = None,
    poll_s: float = 0.1,
) -> T:
    """``work(report)`` in a forked child, where ``report(*args)`` reaches ``on_progress``
    here: its value, or its exception raised here; :class:`Stopped` or
    :class:`StageTimeout` once the child has been killed for ``stop`` or ``limit_s``."""
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        os.close(read_fd)
        try:
            _child(work, write_fd)
        finally:
            os._exit(0)
    os.close(write_fd)
    started = time.monotonic()
    buffer = bytearray()
    answer: tuple | None = None
    reaped = False
    try:
        while answer is None:
            ready, _, _ = select.select([read_fd], [], [], poll_s)
            if ready:
                data = os.read(read_fd, 1 << 20)
                if not data:
                    break  # the child closed its end without an answer
                buffer += data
                for frame in read_frames(buffer):
                    if frame[0] == "progress":
                        if on_progress is not None:
                            on_progress(*frame[1])
                    else:
                        answer = frame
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
    if answer is None:
        how = (
            f"signal {-os.waitstatus_to_exitcode(status)}"
            if os.WIFSIGNALED(status)
            else "no answer"
        )
        raise ChildDied(f"the stage's process ended without a result ({how})")
    kind, value = answer
    if kind == "error":
        raise value
    return value
