"""Random worker kills on the embedded default (`panoplan serve`): each trial submits a
job, SIGKILLs serve's Celery worker (and its pool) at a random moment of the job, and lets
serve restart it; every job must then finish once, with outputs that pass the contract.

    python bench/random_kills.py [--trials 8] [--seed 0] [--out bench/out/random_kills]

Prints the trials, the jobs the service holds, how many were lost (not succeeded), doubled
(more jobs than submitted) or left invalid outputs, and the stage each kill landed in.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from embedded_serve import start_serve, stop_serve, tour_files  # noqa: E402

from pipeline.contract import ContractError, validate_outputs  # noqa: E402
from pipeline.export import OUTPUT_FILES  # noqa: E402

FINAL = ("succeeded", "failed", "cancelled")


def children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "random_kills")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as scratch:
        tour = Path(scratch) / "tour"
        subprocess.run(
            [sys.executable, "-m", "pipeline.cli", "synth", "--seed", "7", "--rooms", "12",
             "--panos-per-room", "2-3", "--size", "512x256", "--layout-noise", "0",
             "--out", str(tour)],
            cwd=ROOT, check=True, capture_output=True,
        )  # fmt: skip
        serve, base = start_serve(
            Path(scratch) / "data",
            args.out / "serve.log",
            PANOPLAN_STALL_TIMEOUT_S="6",
            PANOPLAN_RECONCILE_INTERVAL_S="1",
            PANOPLAN_WORKER_HEARTBEAT_S="1",
            PANOPLAN_WORKER_TIMEOUT_S="5",
            PANOPLAN_TOUCH_INTERVAL_S="0.5",
        )
        trials = []
        try:
            with httpx.Client(base_url=base, timeout=60) as client:
                # one job without a kill: how long a job takes here
                started = time.monotonic()
                job = client.post(
                    "/v1/jobs", files=tour_files(tour), data={"options": '{"layouts": "gt"}'}
                ).json()
                while client.get(f"/v1/jobs/{job['id']}").json()["state"] not in FINAL:
                    time.sleep(0.2)
                job_seconds = time.monotonic() - started
                for trial in range(args.trials):
                    answer = client.post(
                        "/v1/jobs",
                        files=tour_files(tour),
                        data={"options": '{"layouts": "gt"}', "id": f"kill-{trial}"},
                    )
                    job_id = answer.json()["id"]
                    delay = rng.uniform(0.1, job_seconds)
                    time.sleep(delay)
                    record = client.get(f"/v1/jobs/{job_id}").json()
                    workers = children(serve.pid)
                    if record["state"] not in FINAL and workers:
                        os.killpg(workers[0], signal.SIGKILL)  # the worker and its pool
                    final = record["state"] in FINAL
                    landed = "after the end" if final else record["stage"] or record["state"]
                    deadline = time.monotonic() + 180
                    while (record := client.get(f"/v1/jobs/{job_id}").json())["state"] not in FINAL:
                        if time.monotonic() > deadline:
                            break
                        time.sleep(0.3)
                    valid = False
                    if record["state"] == "succeeded":
                        folder = Path(scratch) / f"download-{trial}"
                        folder.mkdir()
                        for name in OUTPUT_FILES:
                            (folder / name).write_bytes(client.get(record["links"][name]).content)
                        try:
                            validate_outputs(folder)
                            valid = True
                        except ContractError as error:
                            print(f"trial {trial}: {error}")
                    trials.append({"trial": trial, "kill_after_s": round(delay, 2),
                                   "stage": landed, "state": record["state"], "valid": valid})  # fmt: skip
                    print(json.dumps(trials[-1]))
                jobs = client.get("/v1/jobs", params={"limit": 500}).json()["jobs"]
        finally:
            stop_serve(serve)
    submitted = args.trials + 1
    result = {
        "trials": args.trials,
        "job_seconds_without_kill": round(job_seconds, 1),
        "jobs_held": len(jobs),
        "lost": sum(t["state"] != "succeeded" for t in trials),
        "duplicated": max(0, len(jobs) - submitted),
        "invalid_outputs": sum(t["state"] == "succeeded" and not t["valid"] for t in trials),
        "kills_by_stage": {s: sum(t["stage"] == s for t in trials) for s in sorted({t["stage"] for t in trials})},
    }  # fmt: skip
    print(json.dumps(result, indent=1))
    (args.out / "random_kills.json").write_text(json.dumps(result, indent=1) + "\n")
    ok = result["lost"] == result["duplicated"] == result["invalid_outputs"] == 0
    print(f"target: 0 lost, 0 duplicated, 0 invalid outputs: {'MET' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
