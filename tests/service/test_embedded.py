"""``panoplan serve``: the same flows on the embedded broker (kombu filesystem) and SQLite."""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import (
    BIG_OPTIONS,
    KEY_A,
    ROOT,
    auth,
    drop_dir,
    free_port,
    kill_inside_a_later_chunk,
    make_tour,
    private_dir,
    stop_process,
    tour_files,
    validate_results,
)

pytestmark = pytest.mark.integration


def serve_env(data_dir: Path, **extra: str) -> dict[str, str]:
    env = {
        key: value
        for key, value in os.environ.items()
        if not key.startswith("PANOPLAN_")  # the embedded defaults, nothing inherited
    }
    env.update(
        OMP_NUM_THREADS="1",
        PYTHONPATH=str(ROOT),
        PANOPLAN_STALL_TIMEOUT_S="4",
        PANOPLAN_RECONCILE_INTERVAL_S="1",
        PANOPLAN_WORKER_HEARTBEAT_S="1",
        PANOPLAN_WORKER_TIMEOUT_S="5",
        PANOPLAN_VERIFY_MIN_CHUNK="4",
        PANOPLAN_VERIFY_CHUNKS="3",
        PANOPLAN_VERIFY_CHUNKS_PER_PROCESS="3",
    )
    env.update(extra)
    return env


class Embedded:
    def __init__(self, folder: Path, **env: str):
        self.port = free_port()
        self.data_dir = folder / "data"
        self.log = folder / "serve.log"
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "pipeline.cli",
                "serve",
                "--port",
                str(self.port),
                "--data-dir",
                str(self.data_dir),
                "--concurrency",
                "1",
            ],
            cwd=ROOT,
            env=serve_env(self.data_dir, **env),
            stdout=self.log.open("wb"),
            stderr=subprocess.STDOUT,
        )
        self.client = httpx.Client(base_url=f"http://127.0.0.1:{self.port}", timeout=30)

    def wait_ready(self, timeout: float = 60) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.process.poll() is None, self.log.read_text()
            try:
                answer = self.client.get("/readyz")
                if answer.status_code == 200:
                    return answer.json()
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError(self.log.read_text())

    def wait_state(self, job_id: str, headers: dict, timeout: float = 60) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = self.client.get(f"/v1/jobs/{job_id}", headers=headers).json()
            if job["state"] in ("succeeded", "failed", "cancelled"):
                return job
            time.sleep(0.2)
        raise TimeoutError(f"{job_id}: {job}")

    def stop(self) -> None:
        self.client.close()
        # SIGTERM: uvicorn exits and serve stops its worker (warm shutdown) before it returns.
        stop_process(self.process, grace=20)


@pytest.fixture(scope="module")
def embedded() -> Iterator[Embedded]:
    folder = private_dir("embedded")
    service = Embedded(folder)
    try:
        yield service
    finally:
        service.stop()
        drop_dir(folder)


def test_serve_needs_no_server_and_says_it_runs_without_keys(embedded: Embedded) -> None:
    ready = embedded.wait_ready()
    assert ready["checks"]["workers"]["alive"] == 1
    log = embedded.log.read_text()
    assert "no API keys" in log and "loopback" in log and "embedded filesystem broker" in log
    assert (embedded.data_dir / "panoplan.db").is_file()  # SQLite by default
    assert (embedded.data_dir / "broker" / "queue").is_dir()


def test_one_shot_on_the_embedded_broker(embedded: Embedded, synth_tour: Path) -> None:
    embedded.wait_ready()
    tour = synth_tour
    answer = embedded.client.post("/v1/jobs", files=tour_files(tour), data={"options": "{}"})
    assert answer.status_code == 202, answer.text
    job = embedded.wait_state(answer.json()["id"], {})
    validate_results(embedded.client, job, tour, key="")


def test_incremental_on_the_embedded_broker(embedded: Embedded, synth_tour: Path) -> None:
    embedded.wait_ready()
    tour = synth_tour
    created = embedded.client.post(
        "/v1/jobs", json={"upload": "incremental", "options": {"seed": 2}}
    )
    assert created.status_code == 201
    base = f"/v1/jobs/{created.json()['id']}"
    for path in sorted((tour / "panos").iterdir()):
        data = path.read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        put = embedded.client.put(
            f"{base}/panos/{path.name}", content=data, headers={"Content-SHA256": sha}
        )
        assert put.status_code == 201
    zind = (tour / "zind_data.json").read_bytes()
    assert embedded.client.put(f"{base}/layouts/zind_data.json", content=zind).status_code == 201
    assert embedded.client.post(f"{base}/commit").status_code == 202
    job = embedded.wait_state(created.json()["id"], {})
    validate_results(embedded.client, job, tour, key="")


def submit_big(embedded: Embedded, tour: Path) -> str:
    answer = embedded.client.post(
        "/v1/jobs", files=tour_files(tour), data={"options": json.dumps(BIG_OPTIONS)}
    )
    assert answer.status_code == 202, answer.text
    return answer.json()["id"]


def wait_stage(
    embedded: Embedded, job_id: str, stages: tuple[str, ...] = ("verify",), timeout: float = 60
) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        job = embedded.client.get(f"/v1/jobs/{job_id}").json()
        if job["state"] == "running" and job["stage"] in stages:
            return job
        assert job["state"] in ("queued", "running"), job
        assert time.monotonic() < deadline, job
        time.sleep(0.05)


def test_concurrent_one_shot_uploads_on_the_embedded_default(
    embedded: Embedded, tmp_path: Path
) -> None:
    """20 clients POST a tour at once, each with its own id: all are accepted within 10 s,
    /healthz answers within 1 s throughout, no 5xx; a retry with the same id gets the same
    job back, never a second one."""
    embedded.wait_ready()
    files = tour_files(make_tour(tmp_path / "tour", n=3))
    ids = [f"concurrent-{i:02d}-{os.getpid()}" for i in range(20)]
    healthz: list[float] = []
    stop = threading.Event()

    def poll_health() -> None:
        with httpx.Client(base_url=str(embedded.client.base_url), timeout=30) as client:
            while not stop.is_set():
                start = time.monotonic()
                assert client.get("/healthz").status_code == 200
                healthz.append(time.monotonic() - start)
                stop.wait(0.1)

    def post(job_id: str) -> tuple[int, float, str]:
        start = time.monotonic()
        with httpx.Client(base_url=str(embedded.client.base_url), timeout=30) as client:
            answer = client.post("/v1/jobs", files=files, data={"id": job_id})
        return answer.status_code, time.monotonic() - start, answer.json().get("id", "")

    poller = threading.Thread(target=poll_health, daemon=True)
    poller.start()
    try:
        with ThreadPoolExecutor(len(ids)) as pool:
            answers = list(pool.map(post, ids))
            retried = list(pool.map(post, ids[:5]))
    finally:
        stop.set()
        poller.join(timeout=30)
    assert [code for code, _, _ in answers] == [202] * len(ids), answers
    assert max(seconds for _, seconds, _ in answers) < 10, answers
    assert [(code, job_id) for code, _, job_id in retried] == [(200, i) for i in ids[:5]]
    assert healthz and max(healthz) < 1.0, f"/healthz took up to {max(healthz):.2f} s"
    listed = embedded.client.get("/v1/jobs", params={"limit": 100}).json()["jobs"]
    assert sorted(j["id"] for j in listed if j["id"] in ids) == ids, "one job per id"
    for job_id in ids:  # every job ends (cancelled if the worker has not run it yet)
        embedded.client.post(f"/v1/jobs/{job_id}/cancel")
        assert embedded.wait_state(job_id, {})["state"] in ("succeeded", "failed", "cancelled")


def test_cancel_on_the_embedded_broker(
    embedded: Embedded, big_tour: Path, synth_tour: Path
) -> None:
    embedded.wait_ready()
    job_id = submit_big(embedded, big_tour)
    wait_stage(embedded, job_id)
    time.sleep(0.3)
    cancelled = embedded.client.post(f"/v1/jobs/{job_id}/cancel").json()
    assert cancelled["state"] == "cancelled" and cancelled["stages"]["verify"]["progress"] < 1
    # The worker (one process) is free again at once: the next job starts within a couple
    # of seconds, not after the seconds of verification the cancelled job had left.
    cancelled_at = time.monotonic()
    next_id = embedded.client.post("/v1/jobs", files=tour_files(synth_tour)).json()["id"]
    while embedded.client.get(f"/v1/jobs/{next_id}").json()["state"] == "queued":
        assert time.monotonic() - cancelled_at < 3.0, "the cancelled stage still holds the worker"
        time.sleep(0.05)
    done = embedded.wait_state(next_id, {}, timeout=60)
    validate_results(embedded.client, done, synth_tour, key="")
    work = embedded.data_dir / "jobs" / job_id / "out" / ".work"
    assert not (work / "verify.npz").exists()
    assert embedded.client.get(f"/v1/jobs/{job_id}").json()["state"] == "cancelled"


def test_serve_refuses_other_interfaces_without_keys(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline.cli",
            "serve",
            "--host",
            "0.0.0.0",
            "--port",
            str(free_port()),
            "--data-dir",
            str(tmp_path / "d"),
        ],
        cwd=ROOT,
        env=serve_env(tmp_path / "d"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "without API keys" in result.stderr and "PANOPLAN_API_KEYS_FILE" in result.stderr


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def worker_processes(serve_pid: int) -> list[int]:
    """serve's Celery worker and its pool processes."""
    workers = children(serve_pid)
    return workers + [pool for worker in workers for pool in children(worker)]


def wait_gone(pids: list[int], timeout: float = 10.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


def test_serve_with_keys_requires_them_and_stops_its_worker(tmp_path: Path) -> None:
    keys = tmp_path / "keys"
    keys.write_text(f"alice:{KEY_A}\n")
    service = Embedded(tmp_path, PANOPLAN_API_KEYS_FILE=str(keys))
    try:
        service.wait_ready()
        assert service.client.get("/v1/jobs").status_code == 401
        assert service.client.get("/v1/jobs", headers=auth()).status_code == 200
        assert "no API keys" not in service.log.read_text()
        workers = worker_processes(service.process.pid)
        assert len(workers) >= 2, workers  # the worker and its pool
    finally:
        service.stop()  # SIGTERM
    assert service.process.returncode is not None
    assert wait_gone(workers) == []


def children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def wait_worker(embedded: Embedded, killed: list[int], timeout: float = 60) -> int:
    """Serve's Celery worker, once it runs and is none of those ``killed``."""
    deadline = time.monotonic() + timeout
    while True:
        alive = [pid for pid in children(embedded.process.pid) if pid not in killed]
        if alive:
            return alive[0]
        assert time.monotonic() < deadline, embedded.log.read_text()[-3000:]
        time.sleep(0.1)


def test_serve_restarts_a_worker_killed_at_several_points_and_the_job_finishes(
    embedded: Embedded, big_tour: Path
) -> None:
    """One job, three SIGKILLs of serve's worker and its pool: at a seeded random moment of
    the BEV stage, a third into the second verification chunk, and at a seeded random
    moment of stitching or export (outputs half-written). Serve restarts the worker each
    time, the reconciler re-dispatches what was lost, and the job ends once, complete."""
    rng = random.Random(3)
    embedded.wait_ready()
    job_id = submit_big(embedded, big_tour)

    def get() -> dict:
        return embedded.client.get(f"/v1/jobs/{job_id}").json()

    killed: list[int] = []

    def kill_at_random_in(stages: tuple[str, ...], within_s: float) -> None:
        wait_stage(embedded, job_id, stages, timeout=120)
        worker = wait_worker(embedded, killed)
        time.sleep(rng.uniform(0.0, within_s))
        assert get()["state"] == "running", "the kill must land inside the job"
        os.killpg(worker, signal.SIGKILL)
        killed.append(worker)

    kill_at_random_in(("bev",), 0.5)
    running = wait_stage(embedded, job_id, ("verify",), timeout=120)
    worker = wait_worker(embedded, killed)
    kill_inside_a_later_chunk(running, get, lambda: os.killpg(worker, signal.SIGKILL), embedded.log)
    killed.append(worker)
    kill_at_random_in(("stitch", "export"), 0.3)

    job = embedded.wait_state(job_id, {}, timeout=180)
    assert job["state"] == "succeeded", job
    assert embedded.log.read_text().count("restarting it") >= 3
    results = validate_results(embedded.client, job, big_tour, key="")
    assert job["stages"]["verify"]["count"] == job["stages"]["hypotheses"]["count"]
    assert len(results["alignments"]) == job["stages"]["hypotheses"]["count"]
    jobs = embedded.client.get("/v1/jobs", params={"limit": 100}).json()["jobs"]
    assert [j["id"] for j in jobs].count(job_id) == 1


# Last in this module: it kills the module's service.
def test_serve_killed_leaves_no_worker_behind(embedded: Embedded) -> None:
    embedded.wait_ready()
    workers = worker_processes(embedded.process.pid)
    assert workers
    embedded.process.kill()  # no chance to stop the worker itself
    embedded.process.wait()
    assert wait_gone(workers) == [], "the worker outlived serve"
