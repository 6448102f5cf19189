"""Fixtures for the service tests: tours, databases, Redis, uvicorn and worker processes.

Every process a test starts is stopped by a finalizer, whatever the test's outcome.
Worker processes run with OMP_NUM_THREADS=1 and a concurrency of 1 (the test
machine is small and shared).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from api.serve import worker_command
from pipeline.export import OUTPUT_FILES

ROOT = Path(__file__).resolve().parents[2]
KEY_A = "alice-key-0123456789abcdef"
KEY_B = "bob-key-0123456789abcdef00"
KEY_ADMIN = "admin-key-0123456789abcdef"
KEYS = f"alice:{KEY_A},bob:{KEY_B},admin:{KEY_ADMIN}"
EXAMPLE_TOUR = ROOT / "examples" / "tour_small"


def auth(key: str = KEY_A) -> dict[str, str]:
    """Headers for a key; none for "" (the embedded default without keys)."""
    return {"Authorization": f"Bearer {key}"} if key else {}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def jpeg_bytes(width: int = 1024, height: int = 512, shade: int = 120) -> bytes:
    image = np.full((height, width, 3), (200, 90, shade), np.uint8)
    image[:, : width // 3] = (shade, 30, 30)  # some structure, so the JPEG is not trivial
    return cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()


def png_bytes(width: int = 1024, height: int = 512) -> bytes:
    image = np.full((height, width, 3), (30, 200, 10), np.uint8)
    return cv2.imencode(".png", image)[1].tobytes()


def horizon_net_bytes(width: int = 1024) -> bytes:
    """A HorizonNet-format prediction of a round room with one door, as the layout stage reads it."""
    height = width // 2
    prediction = {
        "image_width": width,
        "image_height": height,
        "room_shape": {
            "raw_predictions": {
                "floor_boundary": [0.7 * height] * width,
                "floor_boundary_uncertainty": [1.0] * width,
            }
        },
        "wall_features": {"door": [[0.2, 0.25]], "window": [], "opening": []},
    }
    return json.dumps({"predictions": prediction}).encode()


def decode_png(data: bytes) -> np.ndarray:
    assert data.startswith(b"\x89PNG"), data[:8]
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.size > 0
    return image


def make_tour(root: Path, n: int = 4) -> Path:
    """A hand-made tour for upload-only tests: n JPEG panos and a minimal zind_data.json.

    Never run through a worker (its zind_data.json has no rooms); jobs that run use
    ``synth_tour`` or ``big_tour``.
    """
    (root / "panos").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        (root / "panos" / f"pano_{i:02d}.jpg").write_bytes(jpeg_bytes(shade=20 * i))
    (root / "zind_data.json").write_text(json.dumps({"merger": {}}))
    return root


def tour_files(tour: Path) -> list[tuple[str, tuple[str, bytes, str]]]:
    """Multipart fields of a tour directory: panos and layouts."""
    files = []
    for path in sorted((tour / "panos").iterdir()):
        kind = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
        files.append(("panos", (path.name, path.read_bytes(), kind)))
    if (tour / "zind_data.json").is_file():
        files.append(
            (
                "layouts",
                ("zind_data.json", (tour / "zind_data.json").read_bytes(), "application/json"),
            )
        )
    for path in (
        sorted((tour / "horizon_net").glob("*.json")) if (tour / "horizon_net").is_dir() else []
    ):
        files.append(("layouts", (path.name, path.read_bytes(), "application/json")))
    return files


def postgres_answers() -> bool:
    if os.environ.get("PANOPLAN_TEST_NO_POSTGRES"):
        return False  # run the suite on SQLite although PostgreSQL answers
    try:
        import psycopg2

        psycopg2.connect(
            host="127.0.0.1", port=5432, user="postgres", dbname="test", connect_timeout=2
        ).close()
        return True
    except Exception:  # noqa: BLE001
        return False


HAS_POSTGRES = postgres_answers()


class Database:
    """A uniquely named PostgreSQL database when PostgreSQL answers, else a SQLite file."""

    def __init__(self, folder: Path):
        self.name = f"panoplan_test_{uuid.uuid4().hex[:12]}"
        if HAS_POSTGRES:
            self._admin("CREATE DATABASE " + self.name)
            self.url = f"postgresql+psycopg2://postgres@127.0.0.1:5432/{self.name}"
        else:
            self.url = f"sqlite:///{folder / 'panoplan.db'}"

    @staticmethod
    def _admin(sql: str) -> None:
        import psycopg2

        connection = psycopg2.connect(host="127.0.0.1", port=5432, user="postgres", dbname="test")
        connection.autocommit = True
        try:
            connection.cursor().execute(sql)
        finally:
            connection.close()

    def drop(self) -> None:
        if not HAS_POSTGRES:
            return
        from core import db

        for key, engine in list(db._engines.items()):
            if key[1] == self.url:
                engine.dispose()
                del db._engines[key]
                db._makers.pop(key, None)
        for key in [k for k in db._readers if k[1] == self.url]:
            db._readers.pop(key).kw["bind"].dispose()
        self._admin(f"DROP DATABASE IF EXISTS {self.name} WITH (FORCE)")


class RedisServer:
    """A private redis-server without persistence, so a restart loses every message."""

    def __init__(self, folder: Path):
        self.port = free_port()
        self.folder = folder
        self.process: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.process = subprocess.Popen(
            [
                "redis-server",
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--save",
                "",
                "--appendonly",
                "no",
                "--dir",
                str(self.folder),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("redis-server did not start")

    def stop(self) -> None:
        if self.process and self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.process = None


def stop_process(process: subprocess.Popen | None, grace: float = 5.0) -> None:
    if process is None or process.poll() is not None:
        return
    process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


class Service:
    """uvicorn on loopback plus Celery worker processes, with one data directory."""

    def __init__(self, folder: Path, broker_url: str | None, database_url: str, **env: str):
        self.folder = folder
        self.data_dir = folder / "data"
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "PYTHONPATH": str(ROOT),
            "PANOPLAN_DATA_DIR": str(self.data_dir),
            "PANOPLAN_DATABASE_URL": database_url,
            "PANOPLAN_API_KEYS": KEYS,
            "PANOPLAN_STALL_TIMEOUT_S": "4",
            "PANOPLAN_RECONCILE_INTERVAL_S": "1",
            "PANOPLAN_WORKER_HEARTBEAT_S": "1",
            "PANOPLAN_WORKER_TIMEOUT_S": "5",
            "PANOPLAN_TOUCH_INTERVAL_S": "0.5",
            "PANOPLAN_PROGRESS_INTERVAL_S": "0.05",  # a chunk verifies in about 0.1-0.3 s
            "PANOPLAN_WEBHOOK_BACKOFF_S": "0.2",
            "PANOPLAN_WEBHOOK_ALLOW_PRIVATE": "1",  # the tests' receivers listen on loopback
            "PANOPLAN_VERIFY_MIN_CHUNK": "4",
            "PANOPLAN_VERIFY_CHUNKS": "4",
            "PANOPLAN_VERIFY_CHUNKS_PER_PROCESS": "4",
            **env,
        }
        if broker_url:
            self.env["PANOPLAN_BROKER_URL"] = broker_url
        else:
            self.env.pop("PANOPLAN_BROKER_URL", None)
        self.api: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []
        self.logs = folder / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.client = httpx.Client(base_url=self.base, timeout=30)

    def _log(self, name: str):  # noqa: ANN202
        return open(self.logs / f"{name}.log", "ab")  # noqa: SIM115 - closed with the process

    def start_api(self) -> None:
        self.api = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "--factory",
                "api.main:app_from_env",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--log-level",
                "warning",
            ],
            cwd=ROOT,
            env=self.env,
            stdout=self._log("api"),
            stderr=subprocess.STDOUT,
        )
        self.wait_for("/healthz", 30)

    def start_worker(self, concurrency: int = 1) -> subprocess.Popen:
        name = f"w{len(self.workers)}-{uuid.uuid4().hex[:6]}@%h"
        worker = subprocess.Popen(
            worker_command(concurrency, name),
            cwd=ROOT,
            env=self.env,
            stdout=self._log(f"worker{len(self.workers)}"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.workers.append(worker)
        return worker

    def kill_worker(self, worker: subprocess.Popen) -> None:
        """SIGKILL the worker and its pool children at once (no warm shutdown, no requeue)."""
        os.killpg(worker.pid, signal.SIGKILL)
        worker.wait()

    def wait_for(self, path: str, timeout: float) -> httpx.Response:
        deadline = time.monotonic() + timeout
        while True:
            try:
                answer = self.client.get(path)
                if answer.status_code == 200:
                    return answer
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"{path} did not answer 200 in {timeout} s; see {self.logs}")
            time.sleep(0.2)

    def wait_ready(self, timeout: float = 60) -> None:
        self.wait_for("/readyz", timeout)

    def wait_state(
        self, job_id: str, states: tuple[str, ...], timeout: float = 90, key: str = KEY_A
    ) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            job = self.client.get(f"/v1/jobs/{job_id}", headers=auth(key)).json()
            if job.get("state") in states:
                return job
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"job {job_id} is {job.get('state')} after {timeout} s: {job}; logs in {self.logs}"
                )
            time.sleep(0.2)

    def stop(self) -> None:
        self.client.close()
        for worker in self.workers:
            if worker.poll() is None:
                try:
                    os.killpg(worker.pid, signal.SIGTERM)
                    worker.wait(timeout=10)
                except (subprocess.TimeoutExpired, ProcessLookupError):
                    try:
                        os.killpg(worker.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    worker.wait()
        stop_process(self.api)


def private_dir(label: str) -> Path:
    # Why not pytest's tmp_path: pytest keeps only the last 3 base folders of a user, so
    # another session started on this shared machine could delete ours mid-test.
    return Path(tempfile.mkdtemp(prefix=f"panoplan-{label}-"))


def drop_dir(path: Path) -> None:
    if not os.environ.get("PANOPLAN_KEEP_TEST_DIRS"):
        shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def tmp_path() -> Iterator[Path]:  # noqa: F811 - deliberately shadows pytest's (see private_dir)
    path = private_dir("test")
    yield path
    drop_dir(path)


def synthesize(
    out: Path,
    seed: int = 5,
    rooms: int = 5,
    panos_per_room: str = "1-2",
    size: str = "1024x512",
) -> Path:
    """A synthetic tour from ``panoplan synth`` (panos, zind_data.json, horizon_net/)."""
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline.cli",
            "synth",
            "--seed",
            str(seed),
            "--out",
            str(out),
            "--rooms",
            str(rooms),
            "--panos-per-room",
            panos_per_room,
            "--layout-noise",
            "0",
            "--size",
            size,
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    return out


@pytest.fixture(scope="session")
def synth_tour() -> Iterator[Path]:
    folder = private_dir("synth")
    yield synthesize(folder / "tour")
    drop_dir(folder)


# A floor big enough that its real verification takes seconds (for the cancel, progress,
# SIGKILL, Redis restart and time-limit tests): BIG_OPTIONS pick the geometric verifier, and
# the threshold's way of choosing alignments (these tests are about the service; the floor's
# assembly, seconds on this many panos, is tested on the small tours and in test_assemble).
# 16 rooms: 32 panos, 3,816 hypotheses, 3 to 6 s of verification on 2 cores here. A cancel
# kills the running stage's process at once, and the kill tests time their kill by the first
# chunk's own length, so the floor need not be bigger.
BIG_TOUR = {"seed": 7, "rooms": 16, "panos_per_room": "2-3", "size": "512x256"}
BIG_OPTIONS = {"verifier": "geometric", "assembly": "threshold"}


@pytest.fixture(scope="session")
def big_tour() -> Iterator[Path]:
    folder = private_dir("bigtour")
    yield synthesize(folder / "tour", **BIG_TOUR)
    drop_dir(folder)


@pytest.fixture
def tour(tmp_path: Path) -> Path:
    return make_tour(tmp_path / "tour")


@pytest.fixture
def database(tmp_path: Path) -> Iterator[Database]:
    db = Database(tmp_path)
    yield db
    db.drop()


def finished_chunks(log: Path) -> int:
    """Verification chunks a worker log says succeeded."""
    text = log.read_text(errors="replace") if log.is_file() else ""
    return sum(
        "panoplan.verify_chunk[" in line and "succeeded in" in line for line in text.splitlines()
    )


def kill_inside_a_later_chunk(job: dict, get, kill, log: Path) -> dict:  # noqa: ANN001
    """Wait for the first verification chunk to finish, then kill a third into the next.

    The worker runs one pool process, so the job has several chunks run one after the
    other (PANOPLAN_VERIFY_CHUNKS_PER_PROCESS); the first one's time (from its worker's
    ``log``) tells where the next one's middle is on this machine today.
    """
    before = finished_chunks(log)
    started = time.monotonic()
    deadline = started + 60
    while finished_chunks(log) == before and time.monotonic() < deadline:
        time.sleep(0.05)
    chunk_s = time.monotonic() - started
    time.sleep(min(chunk_s / 3, 2.0))
    running = get()
    assert running["state"] == "running" and running["stage"] == "verify", running
    assert 0 < running["stages"]["verify"]["progress"] < 1.0, running["stages"]["verify"]
    assert finished_chunks(log) == before + 1, "the second chunk ended before the kill"
    kill()  # SIGKILL: no warm shutdown, no ack, the message stays unacked
    return running


def validate_results(client: httpx.Client, job: dict, tour: Path, key: str = KEY_A) -> dict:
    """Download every result of a succeeded job and check it against the output contract."""
    assert job["state"] == "succeeded", job
    assert job["progress"] == 1.0 and job["error"] is None
    assert all(s["state"] == "done" and s["seconds"] is not None for s in job["stages"].values())
    # the job record carries the floorplan's quality verdict
    assert job["quality"]["verdict"] in ("good", "doubtful", "poor"), job["quality"]
    base = f"/v1/jobs/{job['id']}"
    pano_ids = sorted(p.stem for p in (tour / "panos").iterdir())

    geo = client.get(f"{base}/floorplan.geojson", headers=auth(key))
    assert geo.status_code == 200 and geo.headers["content-type"].startswith("application/geo+json")
    collection = geo.json()
    assert collection["type"] == "FeatureCollection"
    assert collection["properties"]["units"] == "meters"
    assert isinstance(collection["properties"]["components"], list)
    panos = [f for f in collection["features"] if f["properties"]["kind"] == "pano"]
    assert sorted(f["properties"]["pano_id"] for f in panos) == pano_ids  # each exactly once

    png = client.get(f"{base}/floorplan.png", headers=auth(key))
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert decode_png(png.content).shape[0] > 0

    alignments = client.get(f"{base}/alignments.json", headers=auth(key)).json()
    assert isinstance(alignments, list)
    fields = {
        "id",
        "pano_a",
        "pano_b",
        "wdo_type",
        "wdo_a",
        "wdo_b",
        "rotation_case",
        "relative_pose",
        "score",
        "accepted",
        "decision",
    }
    for item in alignments:
        assert fields <= set(item), set(item) ^ fields
        assert 0.0 <= item["score"] <= 1.0 and item["wdo_type"] in ("door", "window", "opening")
        assert {item["pano_a"], item["pano_b"]} <= set(pano_ids)
    scores = [a["score"] for a in alignments]
    assert scores == sorted(scores, reverse=True)

    # The paginated view walks the same list.
    seen, cursor = [], None
    while True:
        params = {"limit": 7, **({"cursor": cursor} if cursor else {})}
        page = client.get(f"{base}/alignments", params=params, headers=auth(key)).json()
        seen += [a["id"] for a in page["items"]]
        cursor = page["next_cursor"]
        if not cursor:
            break
    assert seen == [a["id"] for a in alignments]

    report = client.get(f"{base}/report.json", headers=auth(key))
    assert report.status_code == 200 and isinstance(report.json(), dict)
    if "stages" in report.json():
        # A real reconstruction: the project's own contract validator, on the downloaded files.
        from pipeline.contract import validate_outputs

        folder = private_dir("download")
        try:
            for name in OUTPUT_FILES:  # every output file, as the job's links name them
                answer = client.get(job["links"][name], headers=auth(key))
                assert answer.status_code == 200, (name, answer.text)
                (folder / name).write_bytes(answer.content)
            if report.json().get("layouts") == "model":  # the layout model's files too
                listing = client.get(f"{base}/model_layouts", headers=auth(key)).json()
                (folder / "layouts").mkdir()
                for item in listing["items"]:
                    answer = client.get(item["url"], headers=auth(key))
                    assert answer.status_code == 200, answer.text
                    (folder / "layouts" / item["name"]).write_bytes(answer.content)
            validate_outputs(folder, pano_ids)
        finally:
            drop_dir(folder)
    return {"geojson": collection, "alignments": alignments, "report": report.json()}


@pytest.fixture(scope="session")
def stack() -> Iterator[Service]:
    """uvicorn, two worker processes, a private Redis and a database, shared by the
    integration and workbench tests that do not crash anything (starting processes is the
    slow part)."""
    folder = private_dir("stack")
    database = Database(folder)
    redis = RedisServer(folder)
    redis.start()
    service = Service(folder / "svc", redis.url, database.url)
    try:
        service.start_api()
        service.start_worker(concurrency=2)
        service.wait_ready(60)
        yield service
    finally:
        service.stop()
        redis.stop()
        database.drop()
        drop_dir(folder)
