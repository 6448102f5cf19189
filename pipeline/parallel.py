"""Work split over forked processes, for the stages whose hot loops are Python and numpy
calls that one process runs on one core.

The children are forked (Linux), so they share what the parent has loaded (copy on write)
and need nothing pickled on the way in; what each part returns, its progress and any
exception come back as pickled frames through a pipe. A child dies with its parent.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pickle
import select
import signal
import struct
from collections.abc import Callable, Iterator
from typing import BinaryIO, TypeVar

import cv2

T = TypeVar("T")

PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a forked child: be killed (SIGKILL) when the parent dies, however it dies."""
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


@contextlib.contextmanager
def opencv_threads(count: int) -> Iterator[None]:
    """OpenCV's thread count while the block runs, for the children it forks: set in the
    parent, since changing it in a forked child can deadlock on the pool it inherited."""
    previous = cv2.getNumThreads()
    cv2.setNumThreads(count)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


def send_frame(pipe: BinaryIO, frame: tuple) -> None:
    data = pickle.dumps(frame)
    pipe.write(struct.pack("!Q", len(data)) + data)
    pipe.flush()


def read_frames(buffer: bytearray) -> list[tuple]:
    """Whole frames at the front of ``buffer``, removed from it."""
    frames = []
    while len(buffer) >= 8:
        (size,) = struct.unpack("!Q", buffer[:8])
        if len(buffer) < 8 + size:
            break
        frames.append(pickle.loads(bytes(buffer[8 : 8 + size])))
        del buffer[: 8 + size]
    return frames


def map_forked(
    work: Callable[[int, Callable[[float], None]], T],
    parts: int,
    processes: int,
    progress: Callable[[float], None] | None = None,
) -> list[T]:
    """``[work(0, report), ..., work(parts - 1, report)]``, the parts shared out over
    ``processes`` forked children (in this process when one is asked for or one part is
    given); ``report(fraction)`` tells how far a part is, and ``progress`` hears the mean
    over the parts. The first exception of a part is raised here, the children killed."""
    done = [0.0] * parts

    def overall(part: int, fraction: float) -> None:
        done[part] = fraction
        if progress is not None:
            progress(sum(done) / parts)

    processes = max(1, min(processes, parts))
    if processes == 1:
        return [work(k, lambda f, k=k: overall(k, f)) for k in range(parts)]
    children: dict[int, tuple[int, bytearray]] = {}  # read fd -> (pid, buffer)
    for child in range(processes):
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: never returns into the caller's code
            os.close(read_fd)
            try:
                _child(work, range(child, parts, processes), write_fd)
            finally:
                os._exit(0)
        os.close(write_fd)
        children[read_fd] = (pid, bytearray())
    results: dict[int, T] = {}
    try:
        while children:
            ready, _, _ = select.select(list(children), [], [])
            for fd in ready:
                pid, buffer = children[fd]
                data = os.read(fd, 1 << 20)
                if not data:
                    os.close(fd)
                    os.waitpid(pid, 0)
                    del children[fd]
                    continue
                buffer += data
                for kind, part, value in read_frames(buffer):
                    if kind == "error":
                        raise value
                    if kind == "progress":
                        overall(part, value)
                    else:
                        results[part] = value
    finally:
        for fd, (pid, _) in children.items():
            os.close(fd)
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)
    missing = [k for k in range(parts) if k not in results]
    if missing:
        raise RuntimeError(f"parts {missing} ended without a result (their process died)")
    return [results[k] for k in range(parts)]


def _child(work: Callable[[int, Callable[[float], None]], T], parts: range, write_fd: int) -> None:
    with os.fdopen(write_fd, "wb") as pipe:
        die_with_parent()
        for part in parts:
            try:
                value = work(part, lambda f, part=part: send_frame(pipe, ("progress", part, f)))
                send_frame(pipe, ("value", part, value))
            except BaseException as error:  # noqa: BLE001 - every failure goes to the parent
                try:
                    send_frame(pipe, ("error", part, error))
                except Exception:  # noqa: BLE001 - an exception that cannot be pickled
                    message = f"{type(error).__name__}: {error}"
                    send_frame(pipe, ("error", part, RuntimeError(message)))
                return
