"""Crash-safe file writes: a reader sees the old file or the new one, never half of one."""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO


@contextmanager
def atomic_writer(path: Path) -> Iterator[BinaryIO]:
    """A binary file that becomes ``path`` only once the block ends without an error:
    written to a temporary file beside it, synced, then renamed over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with atomic_writer(path) as handle:
        handle.write(data)


def file_sha256(path: Path) -> str:
    """SHA-256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def readable_json(value: Any, levels: int = 2) -> str:
    """JSON with the members of its outer ``levels`` of objects one per line, and a list's
    items one per line, each item whole on its line: a floorplan's features or a tour's
    alignments one per line, as easy to read and diff as indented JSON, but written by
    json's C encoder (``indent=`` makes json fall back to its pure-Python one, five times
    slower on a floorplan)."""
    return _readable(value, levels, 0) + "\n"


def _readable(value: Any, levels: int, depth: int) -> str:
    if depth >= levels or not isinstance(value, (dict, list)) or not value:
        return json.dumps(value)
    pad = " " * (depth + 1)
    if isinstance(value, dict):
        members = [f"{pad}{json.dumps(str(k))}: {_readable(v, levels, depth + 1)}"
                   for k, v in value.items()]  # fmt: skip
        return "{\n" + ",\n".join(members) + "\n" + pad[:-1] + "}"
    members = [pad + json.dumps(v) for v in value]
    return "[\n" + ",\n".join(members) + "\n" + pad[:-1] + "]"


def atomic_write_json(path: Path, value: Any) -> None:
    atomic_write_bytes(path, readable_json(value).encode())


@contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created if missing) held across processes: one
    read-modify-write at a time, whichever API process or worker does it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
