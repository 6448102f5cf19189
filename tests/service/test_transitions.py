"""The job state machine (core.transitions): each move wins once, a stale caller loses, and
no other module changes a job's state."""

from __future__ import annotations

import ast
import threading
from pathlib import Path

import pytest

from core import transitions
from core.config import Settings
from core.db import FINAL_STATES, Job, JobState, session_scope
from tests.service.conftest import KEYS, Database

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def settings(tmp_path: Path, database: Database) -> Settings:
    return Settings(data_dir=tmp_path / "data", database_url=database.url, api_keys=KEYS)


def make(settings: Settings, job_id: str, upload: str = "incremental", webhook: str | None = None):
    with session_scope(settings.resolved_database_url) as session:
        session.add(transitions.new_job(job_id, "alice", upload, {}, webhook))


def read(settings: Settings, job_id: str) -> Job:
    with session_scope(settings.resolved_database_url) as session:
        job = session.get(Job, job_id)
        session.expunge(job)
        return job


def run(settings: Settings, move, *args, **kwargs) -> transitions.Moved:  # noqa: ANN001
    with session_scope(settings.resolved_database_url) as session:
        return move(session, *args, **kwargs)


def test_a_job_moves_through_its_life_and_each_move_wins_once(settings: Settings) -> None:
    make(settings, "j1", webhook="https://example.com/hook")
    assert read(settings, "j1").state == JobState.UPLOADING
    assert run(settings, transitions.commit, "j1").won
    assert not run(settings, transitions.commit, "j1").won, "committed twice"
    job = read(settings, "j1")
    assert job.state == JobState.QUEUED and job.committed_at is not None

    with session_scope(settings.resolved_database_url) as session:
        session.get(Job, "j1").dispatch_token = "t1"
    assert not run(settings, transitions.claim, "j1", 0, "stale", "layout").won
    assert not run(settings, transitions.claim, "j1", 1, "t1", "layout").won
    assert run(settings, transitions.claim, "j1", 0, "t1", "layout").won
    started = read(settings, "j1").started_at
    assert run(settings, transitions.claim, "j1", 0, "t1", "bev").won  # the next stage
    job = read(settings, "j1")
    assert (job.state, job.stage, job.phase) == (JobState.RUNNING, "bev", "executing")
    assert job.started_at == started, "started_at is the first claim's"

    first = run(settings, transitions.finish, settings, "j1", JobState.FAILED, generation=0,
                code="stage_error", message="boom", stage="bev")  # fmt: skip
    assert first.won and first.notify
    again = run(settings, transitions.finish, settings, "j1", JobState.SUCCEEDED, generation=0)
    assert not again.won and not again.notify, "an ended job is not ended twice"
    job = read(settings, "j1")
    assert (job.state, job.error_code, job.error_stage) == (JobState.FAILED, "stage_error", "bev")
    assert job.expires_at is not None and job.webhook_sent

    moved = run(settings, transitions.restart, "j1", JobState.FAILED, 0, {}, {}, 0.0)
    assert moved.won
    assert not run(settings, transitions.restart, "j1", JobState.FAILED, 0, {}, {}, 0.0).won
    job = read(settings, "j1")
    assert (job.state, job.generation, job.error_code, job.finished_at) == (
        JobState.QUEUED, 1, None, None
    )  # fmt: skip
    assert not job.webhook_sent, "a restarted job owes its webhook again"
    ended = run(settings, transitions.finish, settings, "j1", JobState.SUCCEEDED, generation=1)
    assert ended.won and ended.notify
    job = read(settings, "j1")
    assert (job.state, job.progress, job.stage) == (JobState.SUCCEEDED, 1.0, None)


def test_a_cancel_bumps_the_generation_so_stale_work_cannot_finish(settings: Settings) -> None:
    make(settings, "j2", upload="oneshot")
    with session_scope(settings.resolved_database_url) as session:
        session.get(Job, "j2").dispatch_token = "t"
    assert run(settings, transitions.claim, "j2", 0, "t", "verify").won
    cancelled = run(settings, transitions.cancel, settings, "j2", JobState.RUNNING, 0, "verify")
    assert cancelled.won and not cancelled.notify  # no webhook configured
    job = read(settings, "j2")
    assert (job.state, job.generation, job.error_code) == (JobState.CANCELLED, 1, "cancelled")
    # The task that was running it learns it lost: it can neither finish nor claim.
    assert not run(settings, transitions.finish, settings, "j2", JobState.SUCCEEDED,
                   generation=0).won  # fmt: skip
    assert not run(settings, transitions.claim, "j2", 0, "t", "assemble").won
    # A second cancel from the state the caller saw before loses too.
    assert not run(settings, transitions.cancel, settings, "j2", JobState.RUNNING, 0, None).won


def test_an_abandoned_upload_expires_once(settings: Settings) -> None:
    make(settings, "j3")
    assert run(settings, transitions.expire_upload, settings, "j3", 0).won
    job = read(settings, "j3")
    assert (job.state, job.error_code) == (JobState.FAILED, "upload_expired")
    assert job.files_removed_at is not None and job.generation == 1
    assert not run(settings, transitions.commit, "j3").won, "an expired upload cannot commit"


def test_moves_outside_the_table_are_refused_before_touching_the_database(
    settings: Settings,
) -> None:
    make(settings, "j4")
    with pytest.raises(ValueError, match="finish ends a job as succeeded or failed"):
        run(settings, transitions.finish, settings, "j4", JobState.CANCELLED)
    with pytest.raises(ValueError, match="cannot restart a job that is uploading"):
        run(settings, transitions.restart, "j4", JobState.UPLOADING, 0, {}, {}, 0.0)
    with pytest.raises(ValueError, match="cannot cancel a job that is succeeded"):
        run(settings, transitions.cancel, settings, "j4", JobState.SUCCEEDED, 0, None)
    with pytest.raises(ValueError, match="cannot move from succeeded to running"):
        transitions._move(None, "j4", (JobState.SUCCEEDED,), JobState.RUNNING)
    assert read(settings, "j4").state == JobState.UPLOADING
    # the table itself: a final state only ever goes back to queued
    for state in FINAL_STATES:
        assert transitions.MOVES[state] == {JobState.QUEUED}


def _race(settings: Settings, job_id: str) -> dict[str, bool]:
    barrier = threading.Barrier(2)
    results: dict[str, bool] = {}

    def cancel() -> None:
        barrier.wait()
        moved = run(settings, transitions.cancel, settings, job_id, JobState.QUEUED, 0, None)
        results["cancel"] = moved.won

    def finish() -> None:
        barrier.wait()
        moved = run(
            settings, transitions.finish, settings, job_id, JobState.SUCCEEDED, generation=0
        )
        results["finish"] = moved.won

    threads = [threading.Thread(target=cancel), threading.Thread(target=finish)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return results


def test_of_two_processes_racing_one_wins(settings: Settings) -> None:
    """A cancel and a worker's finish race on the same job: exactly one of them wins."""
    for trial in range(8):
        job_id = f"race{trial}"
        make(settings, job_id, upload="oneshot")
        results = _race(settings, job_id)
        assert sorted(results.values()) == [False, True], results
        state = read(settings, job_id).state
        assert state == (JobState.CANCELLED if results["cancel"] else JobState.SUCCEEDED)


def _state_writes(path: Path) -> list[int]:
    """Lines of ``path`` that set a job's state: ``x.state = ...``, ``state=`` inside a
    ``.values(...)`` update, or a ``Job(...)`` record built with a state."""
    lines = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Attribute) and t.attr == "state" for t in node.targets
        ):
            lines.append(node.lineno)
        elif isinstance(node, ast.Call):
            name = getattr(node.func, "attr", getattr(node.func, "id", None))
            if name in ("values", "Job") and any(k.arg == "state" for k in node.keywords):
                lines.append(node.lineno)
    return lines


def test_only_the_state_machine_changes_a_jobs_state() -> None:
    writes = {
        str(path.relative_to(ROOT)): lines
        for package in ("api", "core", "worker")
        for path in sorted((ROOT / package).rglob("*.py"))
        if path.name != "transitions.py" and (lines := _state_writes(path))
    }
    assert not writes, f"job states set outside core/transitions.py: {writes}"
    assert _state_writes(ROOT / "core" / "transitions.py"), "the check finds what it looks for"
