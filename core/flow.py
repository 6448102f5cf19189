"""How a job moves through the stages: dispatch, state changes, stall recovery.

Each step of a job is one broker message carrying (job id, generation, token). The
job record holds the truth: its ``generation`` (bumped by cancel and restart) and
its ``dispatch_token`` (replaced by every dispatch) let a stale or duplicate
message drop itself, so a message delivered twice, a re-dispatch after a lost
message, or a task left over from before a restart cannot run a stage twice at
once or resurrect a cancelled job. What the next step is comes from the job's
workspace on disk (the first unfinished stage), so a job always resumes there.
"""

from __future__ import annotations

import datetime as dt
import logging
import shutil
import uuid
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import func, select, update

from core import transitions
from core.config import Settings
from core.db import (
    ACTIVE_STATES,
    Job,
    JobState,
    VerifyChunk,
    WorkerBeat,
    get_job,
    session_scope,
    utcnow,
)
from core.queue import ensure_broker_dirs, make_celery
from pipeline.run import STAGE_WEIGHTS, STAGES, Workspace

log = logging.getLogger("panoplan.worker")


@dataclass(frozen=True)
class JobPaths:
    root: Path

    @property
    def tour(self) -> Path:
        return self.root / "tour"

    @property
    def out(self) -> Path:
        return self.root / "out"


def job_paths(settings: Settings, job_id: str) -> JobPaths:
    return JobPaths(settings.jobs_dir / job_id)


# Stage outputs a worker process read last, by (path, mtime, size): consecutive verification
# chunks of one job on one process then read the tour and its BEVs once, not once per chunk.
_loaded: OrderedDict[tuple[str, int, int], object] = OrderedDict()
_LOADED_MAX = 4


class CachedWorkspace(Workspace):
    def load(self, name: str):  # noqa: ANN201
        if name not in ("layout", "bev", "hypotheses"):
            return super().load(name)
        path = self.path(name)
        info = path.stat()
        key = (str(path), info.st_mtime_ns, info.st_size)
        if key in _loaded:
            _loaded.move_to_end(key)
            return _loaded[key]
        value = super().load(name)
        _loaded[key] = value
        while len(_loaded) > _LOADED_MAX:
            _loaded.popitem(last=False)
        return value


def cached_workspace(out_dir: Path) -> CachedWorkspace:
    return CachedWorkspace(out_dir)


def overall_progress(stage_progress: dict[str, float]) -> float:
    total = sum(STAGE_WEIGHTS[s] * float(stage_progress.get(s, 0.0)) for s in STAGES)
    return round(min(1.0, max(0.0, total)), 4)


def n_verify_chunks(settings: Settings, n_hypotheses: int, processes: int | None = None) -> int:
    """Chunks for one job: one per live worker process (bounded), never tiny ones."""
    n = min(settings.verify_chunks, n_hypotheses // settings.verify_min_chunk)
    if processes is not None:
        n = min(n, max(1, processes) * settings.verify_chunks_per_process)
    return max(1, n)


def live_processes(settings: Settings) -> int:
    """Worker pool processes with a recent heartbeat (the fan-out's width)."""
    cutoff = utcnow() - dt.timedelta(seconds=settings.worker_timeout_s)
    with session_scope(settings.resolved_database_url) as session:
        return int(
            session.execute(
                select(func.coalesce(func.sum(WorkerBeat.processes), 0)).where(
                    WorkerBeat.seen_at >= cutoff
                )
            ).scalar_one()
        )


def remove_job_files(settings: Settings, job_id: str) -> None:
    shutil.rmtree(job_paths(settings, job_id).root, ignore_errors=True)


_apps: dict[tuple[str, str], object] = {}


def _celery(settings: Settings):  # noqa: ANN202 - a Celery app
    """A Celery app for publishing with these settings (the API may hold several in tests)."""
    ensure_broker_dirs(settings)
    key = (settings.resolved_broker_url, str(settings.broker_dir))
    if key not in _apps:
        _apps[key] = make_celery(settings)
    return _apps[key]


def _limits(settings: Settings) -> dict:
    return {
        "soft_time_limit": settings.stage_soft_time_limit_s,
        "time_limit": settings.stage_hard_time_limit_s,
    }


def dispatch(settings: Settings, job_id: str, generation: int | None = None) -> str | None:
    """Publish the job's next step from its workspace; returns what was sent (or None).

    Committed before publishing, so the task always finds its token in the record. A
    publish that fails (broker down) is logged, not raised: the reconciler re-dispatches
    the job once the broker is back.
    """
    paths = job_paths(settings, job_id)
    messages: list[tuple[str, list]] = []
    with session_scope(settings.resolved_database_url) as session:
        job = get_job(session, job_id)
        if job is None or job.state not in ACTIVE_STATES:
            return None
        if generation is not None and job.generation != generation:
            return None
        workspace = Workspace(paths.out)
        stage = workspace.first_unfinished()
        token = uuid.uuid4().hex
        job.dispatch_token = token
        job.phase = "enqueued"
        job.touched_at = utcnow()
        gen = job.generation
        if stage is None:
            # Everything is on disk already (a stage finished just before a crash).
            notify = transitions.finish(
                session, settings, job_id, JobState.SUCCEEDED, generation=gen
            ).notify
            stage = "finished"
        if stage == "verify" and job.verify_chunks:
            n = job.verify_chunks
            done = set(
                session.execute(
                    select(VerifyChunk.chunk).where(
                        VerifyChunk.job_id == job_id, VerifyChunk.generation == gen
                    )
                ).scalars()
            )
            missing = [c for c in range(n) if c not in done]
            if missing:
                for chunk in missing:
                    messages.append(("panoplan.verify_chunk", [job_id, gen, token, chunk, n]))
            else:
                messages.append(("panoplan.join_verify", [job_id, gen, token, n]))
        else:
            messages.append(("panoplan.stage", [job_id, gen, token, stage]))
    if stage == "finished":
        if notify:
            queue_webhook(settings, job_id)
        return stage
    app = _celery(settings)
    try:
        for name, args in messages:
            app.send_task(name, args=args, **_limits(settings))
    except Exception as error:  # noqa: BLE001 - the reconciler recovers from any broker failure
        log.warning("job %s: could not publish %s (%s); will re-dispatch", job_id, stage, error)
    return stage


def fan_out_verify(settings: Settings, job_id: str, generation: int, n_hypotheses: int) -> None:
    """Record the chunk count for the job, then dispatch (which sends one task per chunk)."""
    with session_scope(settings.resolved_database_url) as session:
        session.execute(
            update(Job)
            .where(Job.id == job_id, Job.generation == generation)
            .values(
                verify_chunks=n_verify_chunks(settings, n_hypotheses, live_processes(settings)),
                verify_joiner=None,
            )
        )
    dispatch(settings, job_id, generation)


def record_chunk(
    settings: Settings,
    job_id: str,
    generation: int,
    chunk: int,
    n: int,
    count: int,
    seconds: float,
    started_at: dt.datetime | None = None,
) -> tuple[int, bool]:
    """Count a finished chunk once; returns (chunks done, whether this task must join).

    Why not a chord: a chord's body never runs once a member fails, and a member that
    runs twice breaks its count. Here a chunk row per (job, generation, chunk) counts
    once however often it runs, and a compare-and-set on ``verify_joiner`` picks one
    joiner (the same chunk again if its task is redelivered mid-join).
    """
    url = settings.resolved_database_url
    with session_scope(url) as session:
        exists = session.get(VerifyChunk, (job_id, generation, chunk))
        if exists is None:
            session.add(
                VerifyChunk(
                    job_id=job_id,
                    generation=generation,
                    chunk=chunk,
                    n_chunks=n,
                    count=count,
                    seconds=seconds,
                    started_at=started_at or utcnow(),
                )
            )
    with session_scope(url) as session:
        done = session.execute(
            select(func.count())
            .select_from(VerifyChunk)
            .where(VerifyChunk.job_id == job_id, VerifyChunk.generation == generation)
        ).scalar_one()
        job = session.execute(
            select(Job).where(Job.id == job_id).with_for_update()
        ).scalar_one_or_none()
        if job is None or job.generation != generation:
            return done, False  # a task left over from before a cancel or restart
        progress = dict(job.stage_progress or {})
        progress["verify"] = max(round(done / n, 4), progress.get("verify", 0.0))
        job.stage_progress = progress
        job.progress = overall_progress(progress)
        if done < n:
            return done, False
        claimed = session.execute(
            update(Job)
            .where(
                Job.id == job_id,
                Job.generation == generation,
                (Job.verify_joiner.is_(None)) | (Job.verify_joiner == chunk),
            )
            .values(verify_joiner=chunk)
        ).rowcount
        return done, claimed == 1


def chunk_seconds(settings: Settings, job_id: str, generation: int) -> tuple[float, float]:
    """(seconds summed over the chunks, wall seconds from the first start to the last end)."""
    with session_scope(settings.resolved_database_url) as session:
        total, first, last = session.execute(
            select(
                func.coalesce(func.sum(VerifyChunk.seconds), 0.0),
                func.min(VerifyChunk.started_at),
                func.max(VerifyChunk.finished_at),
            ).where(VerifyChunk.job_id == job_id, VerifyChunk.generation == generation)
        ).one()
    wall = (last - first).total_seconds() if first and last else float(total)
    return float(total), max(0.0, wall)


def queue_webhook(settings: Settings, job_id: str) -> None:
    try:
        _celery(settings).send_task("panoplan.webhook", args=[job_id])
    except Exception as error:  # noqa: BLE001
        log.warning("job %s: could not queue its webhook: %s", job_id, error)


def queue_depth(settings: Settings) -> int:
    """Messages waiting in the broker (all priorities); raises when the broker is unreachable."""
    if settings.embedded_broker:
        folder = settings.broker_dir / "queue"
        return sum(1 for p in folder.glob("*.panoplan.msg")) if folder.is_dir() else 0
    import redis

    client = redis.Redis.from_url(settings.resolved_broker_url, socket_timeout=2)
    try:
        keys = ["panoplan"] + [f"panoplan\x06\x16{p}" for p in range(1, 10)]
        return int(sum(client.llen(k) for k in keys))
    finally:
        client.close()


def _give_up(settings: Settings, job_id: str) -> bool:
    """Fail a job that keeps getting lost instead of re-dispatching it forever."""
    notify = False
    with session_scope(settings.resolved_database_url) as session:
        job = get_job(session, job_id)
        if job is None or job.state not in ACTIVE_STATES:
            return True
        if job.redispatches <= settings.max_redispatches:
            return False
        notify = transitions.finish(
            session,
            settings,
            job_id,
            JobState.FAILED,
            generation=job.generation,
            code="stage_lost",
            message=f"stage {job.stage or 'layout'} was lost {job.redispatches} times (its "
            "worker died or it ran past the hard time limit, PANOPLAN_STAGE_HARD_TIME_LIMIT_S); "
            "restart the job once the cause is fixed",
            stage=job.stage,
        ).notify
    if notify:
        queue_webhook(settings, job_id)
    return True


def reconcile(settings: Settings) -> list[str]:
    """Re-dispatch the jobs whose message was lost (broker flushed) or whose worker died.

    A job is stalled when nothing touched it for ``stall_timeout_s`` while a task was
    executing it (the worker is gone), or while it waited with an empty queue (the
    message is gone). The compare-and-set on ``touched_at`` keeps two workers'
    reconcilers from both re-dispatching it.
    """
    cutoff = utcnow() - dt.timedelta(seconds=settings.stall_timeout_s)
    with session_scope(settings.resolved_database_url) as session:
        rows = session.execute(
            select(Job.id, Job.phase, Job.touched_at).where(
                Job.state.in_(ACTIVE_STATES), Job.touched_at < cutoff
            )
        ).all()
    if not rows:
        return []
    depth: int | None = None
    redone = []
    for job_id, phase, touched in rows:
        if phase != "executing":
            if depth is None:
                depth = queue_depth(settings)
            if depth > 0:
                continue  # its message is most likely still waiting its turn
        with session_scope(settings.resolved_database_url) as session:
            won = session.execute(
                update(Job)
                .where(Job.id == job_id, Job.touched_at == touched)
                .values(touched_at=utcnow(), redispatches=Job.redispatches + 1)
            ).rowcount
        if won != 1:
            continue
        if _give_up(settings, job_id):
            continue
        log.warning("job %s stalled (%s); re-dispatching", job_id, phase)
        dispatch(settings, job_id)
        redone.append(job_id)
    return redone
