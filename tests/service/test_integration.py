"""The service over real HTTP: uvicorn on loopback, Celery worker processes, a real Redis.

The stack of the first tests is shared by the session (``conftest.stack``; starting processes is the
slow part); the crash tests (SIGKILL'd worker, Redis restart) get their own.
"""

from __future__ import annotations

import hashlib
import http.server
import io
import json
import shutil
import threading
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from pipeline.run import STAGES, Workspace
from tests.service.conftest import (
    BIG_OPTIONS,
    KEY_A,
    KEY_B,
    Database,
    RedisServer,
    Service,
    auth,
    decode_png,
    jpeg_bytes,
    kill_inside_a_later_chunk,
    tour_files,
    validate_results,
)

pytestmark = pytest.mark.integration


def submit(
    service: Service, tour: Path, options: dict | None = None, key: str = KEY_A, **data
) -> dict:
    answer = service.client.post(
        "/v1/jobs",
        files=tour_files(tour),
        data={"options": json.dumps(options or {}), **data},
        headers=auth(key),
    )
    assert answer.status_code == 202, answer.text
    return answer.json()


def get_job(service: Service, job_id: str) -> dict:
    return service.client.get(f"/v1/jobs/{job_id}", headers=auth()).json()


def wait_stage(service: Service, job_id: str, stage: str, timeout: float = 30) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = service.client.get(f"/v1/jobs/{job_id}", headers=auth()).json()
        if job["state"] == "running" and job["stage"] == stage:
            return job
        assert job["state"] in ("queued", "running"), job
        time.sleep(0.1)
    raise TimeoutError(f"job {job_id} never ran {stage}")


class ProgressLog:
    """Every progress figure a job showed while it was polled."""

    def __init__(self) -> None:
        self.overall: list[float] = []
        self.per_stage: dict[str, list[float]] = {}

    def add(self, job: dict) -> dict:
        self.overall.append(job["progress"])
        for name, stage in job["stages"].items():
            self.per_stage.setdefault(name, []).append(stage["progress"])
        return job

    def check(self, moving: tuple[str, ...]) -> None:
        """Progress never goes back, overall or per stage, and ``moving`` stages showed
        figures between 0 and 1 (they report as they go)."""
        assert self.overall == sorted(self.overall), "overall progress never goes back"
        for name, values in self.per_stage.items():
            assert values == sorted(values), (name, values)
        for name in moving:
            assert any(0 < p < 1 for p in self.per_stage[name]), (name, self.per_stage[name])


def test_one_shot_job_runs_to_the_end(stack: Service, synth_tour: Path) -> None:
    job = submit(stack, synth_tour, {"seed": 1, "layouts": "gt"})
    job = stack.wait_state(job["id"], ("succeeded", "failed"), 90)
    results = validate_results(stack.client, job, synth_tour)
    assert job["stages"]["verify"]["count"] == len(results["alignments"]) > 0
    assert results["report"]["hypotheses"]
    best = results["alignments"][0]
    preview = stack.client.get(
        f"/v1/jobs/{job['id']}/alignments/{best['id']}/preview.png", headers=auth()
    )
    assert preview.status_code == 200 and preview.headers["content-type"] == "image/png"
    height, width = decode_png(preview.content).shape[:2]
    assert width > height > 0  # floor | ceiling side by side
    assert stack.client.get(f"/v1/jobs/{job['id']}", headers=auth(KEY_B)).status_code == 404
    answer = stack.client.get(f"/v1/jobs/{job['id']}/floorplan.png", headers=auth(KEY_B))
    assert answer.status_code == 404
    metrics = stack.client.get("/metrics").text
    assert 'panoplan_stage_duration_seconds_count{stage="verify"}' in metrics
    assert "panoplan_workers_alive 1" in metrics


def test_annotator_decisions_re_solve_the_floorplan(stack: Service, synth_tour: Path) -> None:
    job = submit(stack, synth_tour, {"seed": 1, "layouts": "gt"})
    job = stack.wait_state(job["id"], ("succeeded", "failed"), 90)
    base = f"/v1/jobs/{job['id']}"
    alignments = stack.client.get(f"{base}/alignments.json", headers=auth()).json()
    # the whole floor may use any alignment, whatever its score
    used = alignments
    assert any(a["accepted"] for a in used)
    # An annotator rejects every alignment: a re-solve joins nothing.
    for item in used:
        answer = stack.client.patch(
            f"{base}/alignments/{item['id']}", json={"decision": "reject"}, headers=auth()
        )
        assert answer.status_code == 200
    conflicting = {"apply_decisions": True, "from_scratch": True}
    answer = stack.client.post(f"{base}/restart", json=conflicting, headers=auth())
    assert answer.status_code == 422 and "give one of the two" in answer.json()["error"]["message"]
    answer = stack.client.post(f"{base}/restart", json={"apply_decisions": True}, headers=auth())
    assert answer.status_code == 202, answer.text
    done = stack.wait_state(job["id"], ("succeeded", "failed"), 90)
    assert done["state"] == "succeeded", done
    for stage in ("layout", "bev", "hypotheses", "verify"):  # not run again
        assert done["stages"][stage]["seconds"] == job["stages"][stage]["seconds"], stage
    results = validate_results(stack.client, done, synth_tour)
    assert results["report"]["posegraph"]["annotator_rejected"] == len(used)
    assert set(results["report"]["components"]) == {1}
    kept = {a["id"]: a for a in results["alignments"]}
    assert all(kept[a["id"]]["decision"] == "reject" for a in used)
    assert not any(kept[a["id"]]["accepted"] for a in used)


def test_downloads_stay_whole_while_decisions_rewrite_the_alignments(
    stack: Service, synth_tour: Path
) -> None:
    # Each decision rewrites alignments.json (atomically) while annotators read it: every
    # answer over HTTP is one version of the file, whole.
    job = submit(stack, synth_tour, {"seed": 2, "layouts": "gt", "verifier": "oracle"})
    job = stack.wait_state(job["id"], ("succeeded", "failed"), 90)
    assert job["state"] == "succeeded", job
    base = f"/v1/jobs/{job['id']}"
    items = stack.client.get(f"{base}/alignments.json", headers=auth()).json()
    stop = threading.Event()

    def decide() -> None:
        with httpx.Client(base_url=stack.base, timeout=10) as client:
            k = 0
            while not stop.is_set():
                item = items[k % len(items)]
                decision = ("accept", "reject", None)[k % 3]
                client.patch(f"{base}/alignments/{item['id']}", json={"decision": decision},
                             headers=auth())  # fmt: skip
                k += 1

    annotator = threading.Thread(target=decide)
    annotator.start()
    try:
        for _ in range(60):
            answer = stack.client.get(f"{base}/alignments.json", headers=auth())
            assert answer.status_code == 200
            assert len(answer.json()) == len(items)
    finally:
        stop.set()
        annotator.join()


def test_incremental_job_runs_to_the_end(stack: Service, synth_tour: Path) -> None:
    options = {"layouts": "horizon_net"}
    created = stack.client.post(
        "/v1/jobs", json={"upload": "incremental", "options": options}, headers=auth()
    )
    assert created.status_code == 201
    base = f"/v1/jobs/{created.json()['id']}"
    for path in sorted((synth_tour / "panos").iterdir()):
        data = path.read_bytes()
        answer = stack.client.put(
            f"{base}/panos/{path.name}",
            content=data,
            headers={**auth(), "Content-SHA256": hashlib.sha256(data).hexdigest()},
        )
        assert answer.status_code == 201, answer.text
    # A retried PUT (flaky network) replaces, never duplicates.
    first = sorted((synth_tour / "panos").iterdir())[0]
    again = stack.client.put(
        f"{base}/panos/{first.name}", content=first.read_bytes(), headers=auth()
    )
    assert again.status_code == 200
    assert stack.client.post(f"{base}/commit", headers=auth()).status_code == 422  # no layouts yet
    for path in sorted((synth_tour / "horizon_net").iterdir()):
        answer = stack.client.put(
            f"{base}/layouts/{path.name}", content=path.read_bytes(), headers=auth()
        )
        assert answer.status_code == 201 and answer.json()["path"] == f"horizon_net/{path.name}"
    count = len(list((synth_tour / "panos").iterdir()))
    assert stack.client.get(f"{base}/panos", headers=auth()).json()["count"] == count
    assert stack.client.post(f"{base}/commit", headers=auth()).status_code == 202
    job = stack.wait_state(created.json()["id"], ("succeeded", "failed"), 90)
    validate_results(stack.client, job, synth_tour)
    assert job["options"] == options


def test_bad_tour_fails_with_the_reason(stack: Service, synth_tour: Path, tmp_path: Path) -> None:
    tour = tmp_path / "tour"
    shutil.copytree(synth_tour, tour)
    # Refused at upload: a zind_data.json the layout stage could not read.
    (tour / "zind_data.json").write_text('{"not_merger": {}}')
    answer = stack.client.post(
        "/v1/jobs", files=tour_files(tour), data={"options": "{}"}, headers=auth()
    )
    assert answer.status_code == 422 and answer.json()["error"]["code"] == "invalid_layout"
    assert "zind_data.json" in answer.json()["error"]["message"]
    # Accepted, and failed by the layout stage: what only the whole tour shows (a layout
    # that names no uploaded pano).
    zind = json.loads((synth_tour / "zind_data.json").read_text())
    (tour / "zind_data.json").write_text(json.dumps(zind).replace("_pano_", "_photo_"))
    job = submit(stack, tour)
    job = stack.wait_state(job["id"], ("succeeded", "failed"), 30)
    assert job["state"] == "failed"
    assert job["error"]["code"] == "invalid_tour" and job["error"]["stage"] == "layout"
    message = job["error"]["message"]
    assert message.startswith("zind_data.json: names none of the panos"), message
    assert str(stack.data_dir) not in message  # no server path
    answer = stack.client.get(f"/v1/jobs/{job['id']}/floorplan.geojson", headers=auth())
    assert answer.status_code == 409 and answer.json()["error"]["code"] == "not_ready"


def test_progress_cancel_and_restart(stack: Service, big_tour: Path) -> None:
    """Progress is reported while the job runs (verify inside its chunks; bev's per-pano
    figures are checked in test_parallel, as this tour's views take less than one progress
    interval); a cancel stops the running stage promptly; a restart resumes where it stopped."""
    job = submit(stack, big_tour, BIG_OPTIONS)
    before = ProgressLog()
    deadline = time.monotonic() + 60
    while not (job["stage"] == "verify" and job["stages"]["verify"]["progress"] > 0):
        assert job["state"] in ("queued", "running") and time.monotonic() < deadline, job
        time.sleep(0.02)
        job = before.add(get_job(stack, job["id"]))
    before.check(moving=())
    assert len({p for p in before.overall if 0 < p < 1}) >= 5, before.overall
    log = stack.logs / "worker0.log"

    def stopped_tasks() -> int:  # tasks that ended cancelled, or that found the job cancelled
        text = log.read_text()
        return text.count("'cancelled'") + text.count("'dropped'")

    cancelled_before = stopped_tasks()
    started = time.monotonic()
    answer = stack.client.post(f"/v1/jobs/{job['id']}/cancel", headers=auth())
    assert answer.status_code == 200 and answer.json()["state"] == "cancelled"
    assert answer.json()["stages"]["verify"]["progress"] < 1.0
    work = stack.data_dir / "jobs" / job["id"] / "out" / ".work"
    # The running verification chunks stop within a second or two (the watchdog polls every
    # 0.5 s, then the chunk's process is killed) and chunks that start later drop themselves,
    # long before the seconds of real verification left would have ended.
    while stopped_tasks() == cancelled_before and time.monotonic() - started < 10:
        time.sleep(0.1)
    assert time.monotonic() - started < 3.0, "the running stage was not stopped promptly"
    time.sleep(5.0)  # past the time the whole verification would have needed here
    assert not (work / "verify.npz").exists(), "the cancelled stage must not have finished"
    assert (work / "hypotheses.npz").exists()
    kept = {s: answer.json()["stages"][s]["seconds"] for s in ("layout", "bev", "hypotheses")}
    assert get_job(stack, job["id"])["state"] == "cancelled"

    # Restart resumes at the first unfinished stage (verify), keeping the earlier stages' work.
    restarted = stack.client.post(f"/v1/jobs/{job['id']}/restart", headers=auth())
    assert restarted.status_code == 202
    after, done = ProgressLog(), restarted.json()
    deadline = time.monotonic() + 90
    while done["state"] not in ("succeeded", "failed") and time.monotonic() < deadline:
        time.sleep(0.02)  # a chunk verifies in a few tenths of a second: sample it often
        done = after.add(get_job(stack, job["id"]))
    assert done["state"] == "succeeded", done
    after.check(moving=("verify",))
    # progress inside the chunks, not only when one ends
    chunks = done["stages"]["verify"]["chunks"]
    steps = {round(k / chunks, 4) for k in range(chunks + 1)}
    assert any(p not in steps for p in after.per_stage["verify"]), (chunks, after.per_stage)
    for stage, seconds in kept.items():
        assert done["stages"][stage]["seconds"] == seconds, stage  # not run again
    assert done["stages"]["verify"]["count"] == done["stages"]["hypotheses"]["count"]
    validate_results(stack.client, done, big_tour)


class Receiver(http.server.BaseHTTPRequestHandler):
    calls: list[dict] = []
    fail_first = 2

    def do_POST(self) -> None:  # noqa: N802
        body = json.loads(self.rfile.read(int(self.headers["content-length"])))
        Receiver.calls.append(body)
        status = 500 if len(Receiver.calls) <= Receiver.fail_first else 204
        self.send_response(status)
        self.end_headers()

    def log_message(self, *args) -> None:  # noqa: ANN002
        return None


def test_webhook_is_retried_until_delivered(stack: Service, synth_tour: Path) -> None:
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Receiver)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        Receiver.calls = []
        url = f"http://127.0.0.1:{server.server_address[1]}/hook"
        job = submit(stack, synth_tour, webhook=url)
        stack.wait_state(job["id"], ("succeeded",), 60)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            record = stack.client.get(f"/v1/jobs/{job['id']}", headers=auth()).json()
            if record["webhook"]["delivered_at"]:
                break
            time.sleep(0.2)
        assert record["webhook"]["delivered_at"] and record["webhook"]["attempts"] == 3
        assert len(Receiver.calls) == 3  # two refused, one delivered, and no more
        assert Receiver.calls[-1]["event"] == "job.succeeded"
        assert Receiver.calls[-1]["job"]["id"] == job["id"]
        time.sleep(1.0)
        assert len(Receiver.calls) == 3
    finally:
        server.shutdown()


def test_concurrent_jobs_all_finish(stack: Service, synth_tour: Path) -> None:
    tour = synth_tour
    ids = [submit(stack, tour)["id"] for _ in range(6)]  # three per worker process
    jobs = [stack.wait_state(job_id, ("succeeded", "failed"), 120) for job_id in ids]
    assert [j["state"] for j in jobs] == ["succeeded"] * 6
    for job in jobs[:3]:
        validate_results(stack.client, job, tour)
    listed = stack.client.get(
        "/v1/jobs", params={"state": "succeeded", "limit": 500}, headers=auth()
    ).json()
    assert set(ids) <= {j["id"] for j in listed["jobs"]}


def test_limits_over_http(stack: Service) -> None:
    big = {"panos": ("a.jpg", b"\xff\xd8\xff" + b"\0" * 10, "image/jpeg")}
    answer = stack.client.post("/v1/jobs", files=big, headers=auth())
    assert answer.status_code == 422 and answer.json()["error"]["code"] == "undecodable_image"
    answer = stack.client.post(
        "/v1/jobs", files={"panos": ("a.jpg", jpeg_bytes(), "image/jpeg")}, headers={}
    )
    assert answer.status_code == 401


# --- crashes -----------------------------------------------------------------------------


@pytest.fixture
def own_stack(tmp_path: Path) -> Iterator[tuple[Service, RedisServer]]:
    database = Database(tmp_path)
    redis = RedisServer(tmp_path)
    redis.start()
    service = Service(tmp_path / "svc", redis.url, database.url)
    try:
        service.start_api()
        yield service, redis
    finally:
        service.stop()
        redis.stop()
        database.drop()


def test_worker_killed_mid_verification_and_the_job_still_finishes(
    own_stack: tuple[Service, RedisServer], big_tour: Path
) -> None:
    service, _redis = own_stack
    worker = service.start_worker(concurrency=1)
    service.wait_ready(60)
    job = submit(service, big_tour, BIG_OPTIONS)
    running = wait_stage(service, job["id"], "verify", 60)
    killed = kill_inside_a_later_chunk(
        running,
        lambda: get_job(service, job["id"]),
        lambda: service.kill_worker(worker),
        service.logs / "worker0.log",
    )
    assert get_job(service, job["id"])["state"] == "running"
    service.start_worker(concurrency=1)
    done = service.wait_state(job["id"], ("succeeded", "failed"), 120)
    assert done["state"] == "succeeded", done
    results = validate_results(service.client, done, big_tour)
    # The new worker ran the killed chunk again (and only the chunks not yet counted) ...
    received = [
        sum(
            "panoplan.verify_chunk[" in line and line.endswith("] received")
            for line in (service.logs / f"worker{i}.log").read_text().splitlines()
        )
        for i in (0, 1)
    ]
    chunks = done["stages"]["verify"]["chunks"]
    assert chunks >= 2 and killed["stages"]["verify"]["progress"] > 0
    assert received[1] > 0 and sum(received) > chunks, (received, chunks)
    # ... and every hypothesis was scored exactly once, although one chunk ran twice.
    assert done["stages"]["verify"]["count"] == done["stages"]["hypotheses"]["count"]
    assert len(results["alignments"]) == done["stages"]["hypotheses"]["count"]


def test_redis_restarted_mid_job_and_the_job_still_finishes(
    own_stack: tuple[Service, RedisServer], big_tour: Path, synth_tour: Path
) -> None:
    service, redis = own_stack
    service.start_worker(concurrency=1)
    service.wait_ready(60)
    job = submit(service, big_tour, BIG_OPTIONS)
    queued = submit(service, synth_tour)  # waits in the queue behind the first's steps
    wait_stage(service, job["id"], "verify", 60)
    redis.stop()  # no persistence: every queued message is gone
    time.sleep(1.5)
    redis.start()
    # Restarting the API loses nothing either: the records are in the database.
    service.api.terminate()
    service.api.wait()
    service.start_api()
    for job_id, tour in ((job["id"], big_tour), (queued["id"], synth_tour)):
        done = service.wait_state(job_id, ("succeeded", "failed"), 120)
        assert done["state"] == "succeeded", done
        validate_results(service.client, done, tour)


def test_a_stage_past_its_soft_time_limit_fails_the_job(
    tmp_path: Path, big_tour: Path, synth_tour: Path
) -> None:
    database = Database(tmp_path)
    service = Service(
        tmp_path / "svc",
        None,  # the embedded broker: this test needs no Redis
        database.url,
        # The big tour's learned verification, in one chunk, takes about 8 s on a fast
        # machine and its earlier stages a few tenths each; on a slow one bev may pass 2 s
        # first.
        PANOPLAN_STAGE_SOFT_TIME_LIMIT_S="2",
        PANOPLAN_STAGE_HARD_TIME_LIMIT_S="5",
        PANOPLAN_VISIBILITY_TIMEOUT_S="12",
        PANOPLAN_VERIFY_CHUNKS="1",
    )
    try:
        service.start_api()
        service.start_worker(concurrency=1)
        service.wait_ready(60)
        job = submit(service, big_tour, BIG_OPTIONS | {"verifier": "onnx"})
        done = service.wait_state(job["id"], ("succeeded", "failed"), 60)
        assert done["state"] == "failed", done
        assert done["error"]["code"] == "stage_timeout", done
        stage = done["error"]["stage"]
        assert stage in STAGES[: STAGES.index("verify") + 1], done
        assert "PANOPLAN_STAGE_SOFT_TIME_LIMIT_S" in done["error"]["message"]
        # The stages before it kept their results, and nothing is half-written: no temporary
        # file is left and every stage result there loads (the stopped stage's is there only
        # when the limit struck just after its atomic save).
        workspace = Workspace(service.data_dir / "jobs" / job["id"] / "out")
        assert all(workspace.done(before) for before in STAGES[: STAGES.index(stage)])
        assert not list(workspace.work_dir.glob(".*.tmp"))
        for name in STAGES:
            if workspace.done(name):
                workspace.load(name)
        assert not workspace.done("posegraph")
        # The worker is still there for the next job.
        quick = submit(service, synth_tour)
        assert service.wait_state(quick["id"], ("succeeded", "failed"), 60)["state"] == "succeeded"
    finally:
        service.stop()
        database.drop()


def _photos(tour: Path) -> list[tuple[str, tuple[str, bytes, str]]]:
    return [
        ("panos", (path.name, path.read_bytes(), "image/jpeg"))
        for path in sorted((tour / "panos").iterdir())
    ]


def _check_model_layouts(service: Service, job: dict, tour: Path) -> None:
    results = validate_results(service.client, job, tour)
    assert results["report"]["layouts"] == "model"
    listing = service.client.get(f"/v1/jobs/{job['id']}/model_layouts", headers=auth()).json()
    stems = sorted(p.stem for p in (tour / "panos").iterdir())
    assert [item["name"] for item in listing["items"]] == [f"{s}.json" for s in stems]
    one = service.client.get(listing["items"][0]["url"], headers=auth())
    assert one.status_code == 200
    assert len(one.json()["predictions"]["room_shape"]["raw_predictions"]["floor_boundary"]) == 1024
    missing = service.client.get(f"/v1/jobs/{job['id']}/model_layouts/nope.json", headers=auth())
    assert missing.status_code == 404


def test_photos_only_one_shot_and_zip_jobs_run_to_the_end(stack: Service, synth_tour: Path) -> None:
    answer = stack.client.post(
        "/v1/jobs", files=_photos(synth_tour), data={"options": "{}"}, headers=auth()
    )
    assert answer.status_code == 202, answer.text
    job = stack.wait_state(answer.json()["id"], ("succeeded", "failed"), 120)
    _check_model_layouts(stack, job, synth_tour)

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for path in sorted((synth_tour / "panos").iterdir()):
            archive.write(path, f"photos/panos/{path.name}")
    answer = stack.client.post(
        "/v1/jobs", files={"tour": ("t.zip", buffer.getvalue(), "application/zip")}, headers=auth()
    )
    assert answer.status_code == 202, answer.text
    job = stack.wait_state(answer.json()["id"], ("succeeded", "failed"), 120)
    _check_model_layouts(stack, job, synth_tour)


def test_photos_only_incremental_job_runs_to_the_end(stack: Service, synth_tour: Path) -> None:
    created = stack.client.post("/v1/jobs", json={"upload": "incremental"}, headers=auth())
    assert created.status_code == 201
    base = f"/v1/jobs/{created.json()['id']}"
    for path in sorted((synth_tour / "panos").iterdir()):
        answer = stack.client.put(
            f"{base}/panos/{path.name}", content=path.read_bytes(), headers=auth()
        )
        assert answer.status_code == 201, answer.text
    assert stack.client.post(f"{base}/commit", headers=auth()).status_code == 202
    job = stack.wait_state(created.json()["id"], ("succeeded", "failed"), 120)
    _check_model_layouts(stack, job, synth_tour)
