"""Concurrent one-shot uploads to the embedded default (`panoplan serve`: SQLite, the
filesystem broker, one worker process): acceptance time, /healthz latency throughout, 5xx
answers, duplicates, and whether every job finishes.

    python bench/concurrent_uploads.py [--clients 20] [--out bench/out/concurrent]

Each client POSTs the same small synthetic tour with its own client-chosen id, at once; a
second thread asks /healthz every 0.1 s until every job has ended.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from embedded_serve import start_serve, stop_serve, tour_files  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FINAL = ("succeeded", "failed", "cancelled")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=20)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "concurrent")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        tour = Path(scratch) / "tour"
        subprocess.run(
            [sys.executable, "-m", "pipeline.cli", "synth", "--seed", "5", "--rooms", "3",
             "--panos-per-room", "1-2", "--size", "512x256", "--out", str(tour)],
            cwd=ROOT, check=True, capture_output=True,
        )  # fmt: skip
        serve, base = start_serve(Path(scratch) / "data", args.out / "serve.log")
        try:
            files = tour_files(tour)
            health: list[float] = []
            done = threading.Event()

            def watch() -> None:
                with httpx.Client(base_url=base, timeout=30) as client:
                    while not done.is_set():
                        start = time.perf_counter()
                        client.get("/healthz").raise_for_status()
                        health.append(time.perf_counter() - start)
                        time.sleep(0.1)

            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
            started = time.perf_counter()

            def post(k: int) -> tuple[int, float, str]:
                with httpx.Client(base_url=base, timeout=120) as client:
                    answer = client.post("/v1/jobs", files=files, data={"id": f"concurrent-{k}"})
                    return answer.status_code, time.perf_counter() - started, answer.text[:200]

            with ThreadPoolExecutor(args.clients) as pool:
                answers = list(pool.map(post, range(args.clients)))
            accepted_s = max(t for _, t, _ in answers)
            with httpx.Client(base_url=base, timeout=30) as client:
                states: dict[str, str] = {}
                deadline = time.monotonic() + 900
                while time.monotonic() < deadline:
                    jobs = client.get("/v1/jobs", params={"limit": 200}).json()["jobs"]
                    states = {j["id"]: j["state"] for j in jobs}
                    if len(states) >= args.clients and all(s in FINAL for s in states.values()):
                        break
                    time.sleep(1.0)
                finished_s = time.perf_counter() - started
            done.set()
            watcher.join()
        finally:
            stop_serve(serve)
    codes = [code for code, _, _ in answers]
    result = {
        "clients": args.clients,
        "all_accepted_within_s": round(accepted_s, 2),
        "status_codes": {str(c): codes.count(c) for c in sorted(set(codes))},
        "server_errors": sum(c >= 500 for c in codes),
        "jobs": len(states),
        "duplicates": max(0, len(states) - args.clients),
        "states": {s: list(states.values()).count(s) for s in sorted(set(states.values()))},
        "all_finished_within_s": round(finished_s, 1),
        "healthz_max_s": round(max(health), 3),
        "healthz_over_1s": sum(h > 1.0 for h in health),
        "healthz_calls": len(health),
    }
    print(json.dumps(result, indent=1))
    (args.out / "concurrent_uploads.json").write_text(json.dumps(result, indent=1) + "\n")
    print(
        f"targets: all accepted within 10 s {'MET' if accepted_s <= 10 else 'MISSED'}, "
        f"/healthz within 1 s throughout {'MET' if max(health) <= 1 else 'MISSED'}, "
        f"no 5xx {'MET' if result['server_errors'] == 0 else 'MISSED'}, "
        f"no duplicate {'MET' if len(states) == args.clients else 'MISSED'}, every job finished "
        f"{'MET' if result['states'].get('succeeded', 0) == args.clients else 'MISSED'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
