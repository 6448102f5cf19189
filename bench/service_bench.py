"""Service benchmark (not a test): upload acceptance, GET rate, end-to-end time, verify throughput.

    python bench/service_bench.py --tour TOUR_DIR [--out bench/out/service.json]

Without --tour it synthesizes the 32-pano tour (``panoplan synth --seed 11 --rooms 16
--panos-per-room 2-2 --size 2048x1024 --jpeg-quality 95``, about 15 MB). It starts its
own Redis (no persistence), uvicorn on loopback and Celery worker processes, like the
integration tests, and stops them all at the end. PostgreSQL is used when it answers
on 127.0.0.1:5432, else SQLite.

Figures:
- upload: seconds from the first byte of a one-shot POST of the whole tour to its 202;
- get_rate: GET /v1/jobs/{id} per second from 2 keep-alive client processes;
- end_to_end: POST to `succeeded` through the service (1 worker process), against
  `panoplan reconstruct` on the same tour (its wall time as a command, and the time of
  `reconstruct()` inside it);
- verify: hypotheses verified per second (wall: first chunk start to join) with 1 and
  with 2 worker processes.
"""

from __future__ import annotations

import argparse
import http.client
import json
import multiprocessing
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.service.conftest import (  # noqa: E402 - after the path set-up
    KEY_A,
    Database,
    RedisServer,
    Service,
    auth,
    drop_dir,
    private_dir,
    tour_files,
)


def synthesize_big(out: Path) -> Path:
    subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "synth", "--seed", "11", "--out", str(out),
         "--rooms", "16", "--panos-per-room", "2-2", "--size", "2048x1024",
         "--jpeg-quality", "95"],
        cwd=ROOT, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    return out


def tour_bytes(tour: Path) -> int:
    return sum(p.stat().st_size for p in tour.rglob("*") if p.is_file())


def post_tour(service: Service, tour: Path, options: dict | None = None) -> tuple[float, dict]:
    files = tour_files(tour)
    start = time.perf_counter()
    answer = service.client.post(
        "/v1/jobs", files=files, data={"options": json.dumps(options or {})}, headers=auth()
    )
    seconds = time.perf_counter() - start
    assert answer.status_code == 202, answer.text
    return seconds, answer.json()


def _get_loop(port: int, path: str, seconds: float, queue: multiprocessing.Queue) -> None:
    connection = http.client.HTTPConnection("127.0.0.1", port)
    headers = {"Authorization": f"Bearer {KEY_A}"}
    latencies = []
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        start = time.perf_counter()
        connection.request("GET", path, headers=headers)
        response = connection.getresponse()
        response.read()
        assert response.status == 200, response.status
        latencies.append(time.perf_counter() - start)
    connection.close()
    queue.put(latencies)


def get_rate(service: Service, job_id: str, clients: int = 2, seconds: float = 6.0) -> dict:
    queue: multiprocessing.Queue = multiprocessing.Queue()
    processes = [
        multiprocessing.Process(
            target=_get_loop, args=(service.port, f"/v1/jobs/{job_id}", seconds, queue)
        )
        for _ in range(clients)
    ]
    for process in processes:
        process.start()
    latencies = [value for _ in processes for value in queue.get()]
    for process in processes:
        process.join()
    latencies.sort()
    return {
        "requests": len(latencies),
        "per_second": round(len(latencies) / seconds, 1),
        "p50_ms": round(1000 * latencies[len(latencies) // 2], 2),
        "p99_ms": round(1000 * latencies[int(len(latencies) * 0.99)], 2),
        "clients": clients,
    }


def run_job(service: Service, tour: Path) -> dict:
    cpu_before = service_cpu_s(service)
    start = time.perf_counter()
    _, job = post_tour(service, tour)
    while job["state"] not in ("succeeded", "failed"):
        time.sleep(0.1)  # a polling client; faster polls would take CPU from the worker
        job = service.client.get(f"/v1/jobs/{job['id']}", headers=auth()).json()
    assert job["state"] == "succeeded", job
    verify = job["stages"]["verify"]
    seconds = time.perf_counter() - start
    time.sleep(0.3)  # let the last task's bookkeeping finish before reading the CPU clock
    return {
        "seconds": round(seconds, 3),
        "cpu_s": round(service_cpu_s(service) - cpu_before, 3),
        "stages_s": round(sum(s["seconds"] for s in job["stages"].values()), 3),
        "hypotheses": verify["count"],
        "verify_wall_s": verify.get("wall_seconds", verify["seconds"]),
        "verify_chunks": verify.get("chunks"),
        "verify_per_s": round(
            verify["count"] / max(1e-9, verify.get("wall_seconds", verify["seconds"])), 1
        ),
    }


def tree_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of a live process and its live descendants, from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick
        for task in Path(f"/proc/{pid}/task").iterdir():
            for child in (task / "children").read_text().split():
                total += tree_cpu_s(int(child))
    except (OSError, IndexError, ValueError):
        pass
    return total


def service_cpu_s(service: Service) -> float:
    return tree_cpu_s(service.api.pid) + sum(tree_cpu_s(w.pid) for w in service.workers)


def reconstruct_cli(tour: Path, folder: Path) -> dict:
    out = folder / "cli-out"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "reconstruct", str(tour), "--out", str(out), "--quiet",
         "--jobs", "1"],
        cwd=ROOT, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    report = json.loads((out / "report.json").read_text())
    inside = sum(stage["seconds"] for stage in report["stages"].values())
    return {"command_s": round(wall, 3), "stages_s": round(inside, 3), "cpu_s": round(cpu, 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tour", type=Path, help="tour directory (default: synthesize one)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "service.json")
    parser.add_argument("--repeat", type=int, default=5, help="end-to-end runs per setting")
    args = parser.parse_args()
    os.environ["OMP_NUM_THREADS"] = "1"
    folder = private_dir("bench")
    results: dict = {}
    database = redis = service = None
    try:
        tour = args.tour or synthesize_big(folder / "tour")
        n_panos = len(list((tour / "panos").iterdir()))
        results["tour"] = {"panos": n_panos, "bytes": tour_bytes(tour)}
        database = Database(folder)
        redis = RedisServer(folder)
        redis.start()
        service = Service(
            folder / "svc", redis.url, database.url,
            PANOPLAN_VERIFY_CHUNKS="8", PANOPLAN_VERIFY_MIN_CHUNK="32",
            PANOPLAN_STALL_TIMEOUT_S="60", PANOPLAN_VERIFY_CHUNKS_PER_PROCESS="1",
        )  # fmt: skip
        service.start_api()
        results["database"] = database.url.split(":")[0]

        # Upload acceptance, with no worker running (nothing else competes for the CPU).
        uploads, first_job = [], None
        for _ in range(5):
            seconds, job = post_tour(service, tour)
            uploads.append(seconds)
            first_job = first_job or job
            service.client.post(f"/v1/jobs/{job['id']}/cancel", headers=auth())
        results["upload"] = {
            "best_s": round(min(uploads), 3),
            "median_s": round(statistics.median(uploads), 3),
            "mb": round(tour_bytes(tour) / 1e6, 1),
        }
        print("upload", results["upload"], flush=True)

        results["get_rate"] = get_rate(service, first_job["id"])
        print("get_rate", results["get_rate"], flush=True)

        # Alternate the two so that the load of this shared machine hits both alike.
        service.start_worker(concurrency=1)
        service.wait_ready(60)
        cli, one = [], []
        for _ in range(args.repeat):
            cli.append(reconstruct_cli(tour, folder))
            one.append(run_job(service, tour))
        results["reconstruct"] = {
            "command_s": min(c["command_s"] for c in cli),
            "stages_s": min(c["stages_s"] for c in cli),
            "cpu_s": min(c["cpu_s"] for c in cli),
            "runs_command_s": [c["command_s"] for c in cli],
        }
        results["service_1_worker"] = min(one, key=lambda r: r["seconds"])
        results["service_1_worker"]["runs_s"] = [r["seconds"] for r in one]
        print("reconstruct", results["reconstruct"], flush=True)
        print("service, 1 worker", results["service_1_worker"], flush=True)

        service.start_worker(concurrency=1)
        time.sleep(3)
        two = [run_job(service, tour) for _ in range(args.repeat)]
        results["service_2_workers"] = min(two, key=lambda r: r["seconds"])
        results["service_2_workers"]["runs_s"] = [r["seconds"] for r in two]
        print("service, 2 workers", results["service_2_workers"], flush=True)

        base = results["reconstruct"]["command_s"]
        results["end_to_end_vs_cli"] = round(results["service_1_worker"]["seconds"] / base - 1, 3)
        results["cpu_vs_cli"] = round(
            results["service_1_worker"]["cpu_s"] / results["reconstruct"]["cpu_s"] - 1, 3
        )
        results["cpu_count"] = os.cpu_count()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=2) + "\n")
        print(json.dumps(results, indent=2))
    finally:
        if service:
            service.stop()
        if redis:
            redis.stop()
        if database:
            database.drop()
        drop_dir(folder)
    return 0


if __name__ == "__main__":
    tempfile.tempdir = None
    raise SystemExit(main())
