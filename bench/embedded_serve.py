"""`panoplan serve` for the service benchmarks: the embedded default (SQLite, the
filesystem broker, one worker process) in a scratch folder, on a free loopback port."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def tour_files(tour: Path) -> list[tuple[str, tuple[str, bytes, str]]]:
    """A tour's panos and its zind_data.json as multipart files of a one-shot upload."""
    files = [
        ("panos", (p.name, p.read_bytes(), "image/jpeg"))
        for p in sorted((tour / "panos").iterdir())
    ]
    files.append(
        ("layouts", ("zind_data.json", (tour / "zind_data.json").read_bytes(), "application/json"))
    )
    return files


def start_serve(data_dir: Path, log: Path, **settings: str) -> tuple[subprocess.Popen, str]:
    """serve with its data under ``data_dir`` (nothing else inherited from PANOPLAN_*
    variables but ``settings``), its output in ``log``; returns it and its base URL once
    /readyz answers 200."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PANOPLAN_")}
    env.update(PANOPLAN_DATA_DIR=str(data_dir), OMP_NUM_THREADS="1", **settings)
    port = free_port()
    serve = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "serve", "--port", str(port), "--concurrency", "1"],
        cwd=ROOT, env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                return serve, base
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    stop_serve(serve)
    raise TimeoutError(f"panoplan serve was not ready within 60 s; see {log}")


def stop_serve(serve: subprocess.Popen) -> None:
    serve.send_signal(signal.SIGTERM)
    serve.wait(timeout=30)
