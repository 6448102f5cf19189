"""The job state machine: every change of a job's state is one function here.

Each function is one UPDATE with a compare-and-set on the states it leaves (and, where the
caller knows them, the job's generation and dispatch token), inside the caller's
transaction. Of two processes that try to move the same job at once, exactly one sees
``won``; the other changes nothing and learns it lost. :data:`MOVES` lists every
allowed change, and the functions refuse anything else before touching the database.

    uploading --commit--> queued --claim--> running --finish--> succeeded | failed
    uploading --expire_upload--> failed        queued | running --finish--> failed
    uploading | queued | running --cancel--> cancelled
    succeeded | failed | cancelled --restart--> queued
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, update
from sqlalchemy.orm import Session

from core.config import Settings
from core.db import ACTIVE_STATES, FINAL_STATES, Job, JobState, utcnow

#: state -> the states a job may move to from it
MOVES: dict[JobState, frozenset[JobState]] = {
    JobState.UPLOADING: frozenset({JobState.QUEUED, JobState.CANCELLED, JobState.FAILED}),
    JobState.QUEUED: frozenset(
        {JobState.RUNNING, JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED}
    ),
    JobState.RUNNING: frozenset(
        {JobState.RUNNING, JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED}
    ),
    **{state: frozenset({JobState.QUEUED}) for state in FINAL_STATES},
}


@dataclass(frozen=True)
class Moved:
    """What a transition did: ``won`` when this call moved the job; ``notify`` when the job
    ended with a webhook not yet sent (queue it after the commit)."""

    won: bool
    notify: bool = False


def new_job(job_id: str, owner: str, upload: str, options: dict, webhook: str | None) -> Job:
    """A job's record as it is born: a one-shot upload is queued at once (its files are in
    place), an incremental one is uploading until its commit."""
    now = utcnow()
    oneshot = upload == "oneshot"
    return Job(
        id=job_id,
        owner=owner,
        state=JobState.QUEUED if oneshot else JobState.UPLOADING,
        upload=upload,
        options=options,
        webhook=webhook,
        stage_progress={},
        timings={},
        created_at=now,
        committed_at=now if oneshot else None,
        phase="enqueued" if oneshot else None,
        touched_at=now if oneshot else None,
    )


def commit(session: Session, job_id: str) -> Moved:
    """uploading -> queued: an incremental upload is complete."""
    now = utcnow()
    return _move(session, job_id, (JobState.UPLOADING,), JobState.QUEUED,
                 committed_at=now, phase="enqueued", touched_at=now)  # fmt: skip


def claim(session: Session, job_id: str, generation: int, token: str, stage: str) -> Moved:
    """queued | running -> running: a task takes the step its message (generation and
    dispatch token) was sent for; a stale or duplicate message loses."""
    now = utcnow()
    return _move(session, job_id, ACTIVE_STATES, JobState.RUNNING, generation=generation,
                 token=token, stage=stage, phase="executing", touched_at=now,
                 started_at=func.coalesce(Job.started_at, now))  # fmt: skip


def finish(
    session: Session,
    settings: Settings,
    job_id: str,
    state: JobState,
    *,
    generation: int | None = None,
    code: str | None = None,
    message: str | None = None,
    stage: str | None = None,
) -> Moved:
    """queued | running -> succeeded | failed: the job's work ended (``generation``: only
    if nothing cancelled or restarted it meanwhile)."""
    if state not in (JobState.SUCCEEDED, JobState.FAILED):
        raise ValueError(f"finish ends a job as succeeded or failed, not {state}")
    values = _ended(settings, state, code, message, stage)
    return _end(session, job_id, ACTIVE_STATES, state, generation, values)


def cancel(
    session: Session,
    settings: Settings,
    job_id: str,
    state: JobState,
    generation: int,
    stage: str | None,
) -> Moved:
    """uploading | queued | running -> cancelled, from the state and generation the caller
    saw. The generation bump makes a running task's watchdog kill its stage and every queued
    message of the job drop itself."""
    _require(state, (JobState.UPLOADING, *ACTIVE_STATES), "cancel")
    values = _ended(settings, JobState.CANCELLED, "cancelled", "cancelled by the caller", stage)
    return _end(session, job_id, (state,), JobState.CANCELLED, generation, values, bump=True)


def expire_upload(session: Session, settings: Settings, job_id: str, generation: int) -> Moved:
    """uploading -> failed (``upload_expired``): never committed within the upload TTL; its
    files are to be removed (``files_removed_at`` is set here)."""
    message = (
        f"the upload was not committed within {settings.upload_ttl_s} s "
        "(PANOPLAN_UPLOAD_TTL_S); its files were removed: create the job again"
    )
    values = _ended(settings, JobState.FAILED, "upload_expired", message, None)
    values["files_removed_at"] = utcnow()
    return _end(
        session, job_id, (JobState.UPLOADING,), JobState.FAILED, generation, values, bump=True
    )


def restart(
    session: Session,
    job_id: str,
    state: JobState,
    generation: int,
    timings: dict,
    stage_progress: dict[str, float],
    progress: float,
) -> Moved:
    """succeeded | failed | cancelled -> queued: run again from the first unfinished stage,
    keeping the ``timings`` and ``stage_progress`` of the stages still on disk."""
    _require(state, FINAL_STATES, "restart")
    now = utcnow()
    return _move(
        session, job_id, (state,), JobState.QUEUED, generation=generation,
        bump=True, stage=None, error_code=None, error_message=None, error_stage=None,
        finished_at=None, expires_at=None, timings=timings, stage_progress=stage_progress,
        progress=progress, verify_chunks=None, verify_joiner=None, webhook_sent=False,
        webhook_delivered_at=None, webhook_attempts=0, webhook_error=None, phase="enqueued",
        touched_at=now, redispatches=0,
    )  # fmt: skip


def _require(state: JobState, sources: tuple[JobState, ...], move: str) -> None:
    if state not in sources:
        raise ValueError(f"cannot {move} a job that is {state}")


def _ended(
    settings: Settings, state: JobState, code: str | None, message: str | None, stage: str | None
) -> dict[str, Any]:
    now = utcnow()
    values: dict[str, Any] = {
        "finished_at": now,
        "expires_at": now + dt.timedelta(seconds=settings.retention_s),
        "phase": None,
    }
    if state == JobState.SUCCEEDED:
        values.update(progress=1.0, stage=None)
    else:
        values.update(error_code=code, error_message=message, error_stage=stage)
    return values


def _end(
    session: Session,
    job_id: str,
    sources: Iterable[JobState],
    state: JobState,
    generation: int | None,
    values: dict[str, Any],
    bump: bool = False,
) -> Moved:
    moved = _move(session, job_id, sources, state, generation=generation, bump=bump, **values)
    if not moved.won:
        return moved
    # The webhook is owed once: the same compare-and-set claims its sending.
    claimed = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.webhook.is_not(None), Job.webhook_sent.is_(False))
        .values(webhook_sent=True)
    ).rowcount
    return Moved(True, notify=claimed == 1)


def _move(
    session: Session,
    job_id: str,
    sources: Iterable[JobState],
    state: JobState,
    *,
    generation: int | None = None,
    token: str | None = None,
    bump: bool = False,
    **values: Any,
) -> Moved:
    sources = tuple(sources)
    illegal = [source for source in sources if state not in MOVES[source]]
    if illegal:
        raise ValueError(f"a job cannot move from {', '.join(illegal)} to {state}")
    statement = update(Job).where(Job.id == job_id, Job.state.in_(sources))
    if generation is not None:
        statement = statement.where(Job.generation == generation)
    if token is not None:
        statement = statement.where(Job.dispatch_token == token)
    if bump:
        values["generation"] = Job.generation + 1
    won = session.execute(statement.values(state=state, **values)).rowcount == 1
    return Moved(won)
