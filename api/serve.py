"""``panoplan serve``: the API and a worker on one machine, with a broker that needs no server.

Unless ``PANOPLAN_BROKER_URL`` names one, the broker is kombu's filesystem transport
under the data directory, the database a SQLite file there, so nothing else has
to be installed. Without API keys it serves anonymous calls, on loopback only.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1"}


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "serve",
        help="Run the HTTP API and a worker on this machine (no Redis needed).",
        description=__doc__,
    )
    parser.add_argument("--host", default="127.0.0.1", help="Address to listen on.")
    parser.add_argument("--port", type=int, default=8000, help="Port to listen on.")
    parser.add_argument(
        "--data-dir",
        type=Path,
        default=None,
        help="Job files, database and broker (default: $PANOPLAN_DATA_DIR or ./panoplan-data).",
    )
    parser.add_argument(
        "--concurrency", type=int, default=1, help="Worker processes running stages at once."
    )
    parser.add_argument("--no-worker", action="store_true", help="Run the API only.")
    parser.set_defaults(func=run)
    return parser


def worker_command(concurrency: int, name: str | None = None) -> list[str]:
    """The Celery worker process of a deployment (and of the tests)."""
    return [
        sys.executable,
        "-m",
        "celery",
        "-A",
        "worker.celery_app",
        "worker",
        "--pool",
        "prefork",
        "--concurrency",
        str(concurrency),
        "--without-gossip",
        "--without-mingle",
        "--without-heartbeat",
        "--loglevel",
        "INFO",
        "-n",
        name or f"embedded-{os.getpid()}@%h",
    ]


def _terminate_with_parent() -> None:
    """In the child before exec: SIGTERM when the thread that spawned it is gone (Linux)."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


class WorkerSupervisor:
    """Keeps one Celery worker process running next to the API; restarts it if it dies."""

    def __init__(self, concurrency: int):
        self.command = worker_command(concurrency)
        self.process: subprocess.Popen | None = None
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _spawn(self) -> subprocess.Popen:
        # Its own session: a Ctrl-C in the terminal reaches serve only, which then stops the
        # worker itself (instead of the supervisor seeing it die and starting another). And
        # where serve dies without stopping it (SIGKILL), the kernel sends it SIGTERM: a warm
        # shutdown that finishes the running task, never an orphan worker taking jobs.
        return subprocess.Popen(
            self.command, start_new_session=True, preexec_fn=_terminate_with_parent
        )

    def start(self) -> None:
        self.process = self._spawn()
        self.thread.start()

    def _loop(self) -> None:
        while not self.stopping.is_set():
            process = self.process
            if process is not None and process.poll() is not None and not self.stopping.is_set():
                print(f"panoplan serve: the worker exited ({process.returncode}); restarting it")
                self.process = self._spawn()
            self.stopping.wait(1.0)

    def stop(self) -> None:
        self.stopping.set()
        process = self.process
        if process is None or process.poll() is not None:
            return
        process.send_signal(signal.SIGTERM)  # warm shutdown: the running stage finishes
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run(args: argparse.Namespace) -> int:
    if args.data_dir is not None:
        os.environ["PANOPLAN_DATA_DIR"] = str(args.data_dir)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from core.config import get_settings

    get_settings.cache_clear()
    settings = get_settings()
    if not settings.api_keys_file and not settings.api_keys:
        if not is_loopback(args.host):
            print(
                f"panoplan serve: refusing to listen on {args.host} without API keys; set "
                "PANOPLAN_API_KEYS_FILE (lines of name:key) or listen on 127.0.0.1",
                file=sys.stderr,
            )
            return 2
        os.environ["PANOPLAN_ALLOW_ANONYMOUS"] = "true"
        get_settings.cache_clear()
        settings = get_settings()
        print(
            "panoplan serve: no API keys configured: accepting calls without a key, "
            f"on loopback ({args.host}) only"
        )
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    broker = "embedded filesystem broker" if settings.embedded_broker else settings.broker_url
    print(
        f"panoplan serve: data in {settings.data_dir.resolve()}, broker: {broker}, "
        f"API on http://{args.host}:{args.port} (docs at /docs)"
    )

    import uvicorn

    from api.main import create_app

    app = create_app(settings)
    supervisor = None if args.no_worker else WorkerSupervisor(args.concurrency)
    if supervisor:
        supervisor.start()
    try:
        uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
    finally:
        if supervisor:
            supervisor.stop()
    return 0
