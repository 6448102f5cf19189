"""The durable job state machinery, without processes: chunk counting, stall recovery."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from core import flow
from core.config import Settings
from core.db import Job, VerifyChunk, session_scope, utcnow
from tests.service.conftest import KEYS, Database, make_tour


@pytest.fixture
def settings(tmp_path: Path, database: Database) -> Settings:
    return Settings(
        data_dir=tmp_path / "data",
        database_url=database.url,
        api_keys=KEYS,
        stall_timeout_s=5,
        max_redispatches=2,
    )


def add_job(settings: Settings, job_id: str, state: str = "running", **values) -> None:
    make_tour(flow.job_paths(settings, job_id).tour, n=2)
    with session_scope(settings.resolved_database_url) as session:
        session.add(
            Job(
                id=job_id,
                owner="alice",
                state=state,
                upload="oneshot",
                options={},
                stage_progress={},
                timings={},
                created_at=utcnow(),
                **values,
            )
        )


def test_a_chunk_that_runs_twice_counts_once_and_one_task_joins(settings: Settings) -> None:
    add_job(settings, "j1", verify_chunks=3, generation=4)
    assert flow.record_chunk(settings, "j1", 4, 0, 3, 10, 1.0) == (1, False)
    assert flow.record_chunk(settings, "j1", 4, 0, 3, 10, 1.0) == (1, False)  # redelivered
    assert flow.record_chunk(settings, "j1", 4, 2, 3, 10, 1.0) == (2, False)
    assert flow.record_chunk(settings, "j1", 4, 1, 3, 10, 1.0) == (3, True)  # the last one joins
    # Another chunk task arriving late (a duplicate) must not join again ...
    assert flow.record_chunk(settings, "j1", 4, 2, 3, 10, 1.0) == (3, False)
    # ... but the joiner's own task, redelivered after dying mid-join, must.
    assert flow.record_chunk(settings, "j1", 4, 1, 3, 10, 1.0) == (3, True)
    # Chunks of an older generation (before a restart) never count for the new one.
    assert flow.record_chunk(settings, "j1", 3, 0, 3, 10, 1.0) == (1, False)
    with session_scope(settings.resolved_database_url) as session:
        job = session.get(Job, "j1")
        assert job.stage_progress["verify"] == 1.0
        assert session.query(VerifyChunk).filter_by(job_id="j1", generation=4).count() == 3


def test_stalled_jobs_are_redispatched_then_given_up(settings: Settings) -> None:
    old = utcnow() - dt.timedelta(seconds=60)
    add_job(settings, "dead", phase="executing", touched_at=old)  # its worker died
    add_job(settings, "fresh", phase="executing", touched_at=utcnow())
    add_job(settings, "done", state="succeeded", phase=None, touched_at=old)
    assert flow.reconcile(settings) == ["dead"]
    assert flow.queue_depth(settings) == 1  # its layout stage, sent again
    with session_scope(settings.resolved_database_url) as session:
        job = session.get(Job, "dead")
        assert job.redispatches == 1 and job.phase == "enqueued" and job.dispatch_token
    # A waiting job is left alone while the queue holds messages (its own is likely there).
    with session_scope(settings.resolved_database_url) as session:
        session.get(Job, "dead").touched_at = old
    assert flow.reconcile(settings) == []
    # Once the queue is empty (Redis flushed) it is sent again; past the limit it fails.
    for path in (settings.broker_dir / "queue").glob("*.msg"):
        path.unlink()
    assert flow.reconcile(settings) == ["dead"]
    for path in (settings.broker_dir / "queue").glob("*.msg"):
        path.unlink()
    with session_scope(settings.resolved_database_url) as session:
        session.get(Job, "dead").touched_at = old
    assert flow.reconcile(settings) == []
    with session_scope(settings.resolved_database_url) as session:
        job = session.get(Job, "dead")
        assert job.state == "failed" and job.error_code == "stage_lost"
        assert "PANOPLAN_STAGE_HARD_TIME_LIMIT_S" in job.error_message


def test_progress_is_weighted_by_stage() -> None:
    assert flow.overall_progress({}) == 0.0
    assert flow.overall_progress({s: 1.0 for s in flow.STAGES}) == 1.0
    assert (
        flow.overall_progress({"layout": 1.0, "bev": 1.0, "hypotheses": 1.0, "verify": 0.5})
        == 0.525
    )


def test_chunk_count_follows_the_hypotheses(settings: Settings) -> None:
    assert flow.n_verify_chunks(settings, 0) == 1
    assert flow.n_verify_chunks(settings, settings.verify_min_chunk * 3) == 3
    assert flow.n_verify_chunks(settings, 10**6) == settings.verify_chunks
    # One chunk per live worker process: more would only add hand-overs.
    assert flow.n_verify_chunks(settings, 10**6, processes=1) == 1
    assert flow.n_verify_chunks(settings, 10**6, processes=2) == 2
    assert flow.n_verify_chunks(settings, 10**6, processes=0) == 1


def test_a_stage_result_of_another_version_fails_the_job_as_stale_state(
    settings: Settings,
) -> None:
    from pipeline.data import StateError
    from worker.tasks import StepRun, _handle_error

    add_job(settings, "old", state="running", dispatch_token="t")
    run = StepRun(settings, "old", 0, "t", "verify")
    assert run.begin()
    path = flow.job_paths(settings, "old").out / ".work" / "verify.npz"
    assert _handle_error(None, run, StateError(f"{path}: format version 1")) == "failed"
    with session_scope(settings.resolved_database_url) as session:
        job = session.get(Job, "old")
        assert (job.state, job.error_code, job.error_stage) == ("failed", "stale_state", "verify")
        assert (
            "from_scratch" in job.error_message and str(settings.data_dir) not in job.error_message
        )
