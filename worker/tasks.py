"""Celery tasks: one per stage step, over a job id. They only call the pipeline's functions.

Every task starts by claiming its step in the job record (generation and dispatch
token must match), so a duplicate, stale or cancelled message does nothing. The stage
itself runs in a child process of its own (``worker.isolate``); while it runs, a watchdog
thread touches the record (so the reconciler knows the task is alive) and, when the job
is cancelled, the child is killed at once, even inside a C call. A stage past
``PANOPLAN_STAGE_SOFT_TIME_LIMIT_S`` is killed the same way and fails the job with
``stage_timeout``, naming the stage; it is not dispatched again.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from celery import signals
from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy import func, select, update
from sqlalchemy.exc import OperationalError as DBOperationalError

from core import flow, transitions
from core.config import Settings, get_settings
from core.db import (
    Job,
    JobState,
    StageRun,
    VerifyChunk,
    WorkerBeat,
    get_job,
    session_scope,
    utcnow,
)
from pipeline import run as pipeline
from worker.celery_app import celery_app
from worker.isolate import ChildDied, StageTimeout, Stopped, run_isolated

log = logging.getLogger("panoplan.worker")
T = TypeVar("T")

# Errors worth a retry: the database or the broker was briefly away. Bad input and bugs
# are not retried.
TRANSIENT = (DBOperationalError, ConnectionError, TimeoutError)


class JobCancelled(Exception):
    """Raised inside a running stage when its job was cancelled, restarted or deleted."""


class StepRun:
    """One task's claim on one step of a job."""

    def __init__(self, settings: Settings, job_id: str, generation: int, token: str, stage: str):
        self.settings = settings
        self.url = settings.resolved_database_url
        self.job_id = job_id
        self.generation = generation
        self.token = token
        self.stage = stage
        self.options: dict = {}
        self.cancelled = threading.Event()
        self._last_progress = 0.0

    def begin(self) -> bool:
        with session_scope(self.url) as session:
            moved = transitions.claim(session, self.job_id, self.generation, self.token, self.stage)
            if not moved.won:
                return False
            self.options = dict(get_job(session, self.job_id).options or {})
        return True

    def _still_ours(self) -> bool:
        with session_scope(self.url) as session:
            job = get_job(session, self.job_id)
            return (
                job is not None
                and job.generation == self.generation
                and job.state == JobState.RUNNING
            )

    @contextmanager
    def watch(self) -> Iterator[None]:
        """Touch the record while the body runs; flag ``cancelled`` when the job stops being
        this task's (cancelled, restarted or deleted), which stops :meth:`isolated` work."""
        stop = threading.Event()

        def loop() -> None:
            last_touch = time.monotonic()
            while not stop.wait(0.5):
                try:
                    if not self._still_ours():
                        self.cancelled.set()
                        return
                    if time.monotonic() - last_touch >= self.settings.touch_interval_s:
                        self.touch()
                        last_touch = time.monotonic()
                except Exception as error:  # noqa: BLE001 - a missed touch is harmless
                    log.debug("watchdog of job %s: %s", self.job_id, error)

        thread = threading.Thread(target=loop, name=f"watch-{self.job_id}", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(timeout=5)
        if self.cancelled.is_set():
            raise JobCancelled()

    def isolated(
        self,
        work: Callable[[Callable[..., None]], T],
        on_progress: Callable[..., None],
        workspace: pipeline.Workspace,
        writes: str,
    ) -> T:
        """``work(report)`` in a child process that a cancel or the stage's time limit kills
        at once, inside a C call too (``worker.isolate``); what it reports reaches
        ``on_progress`` in this process. A killed child's half-written result ``writes``
        is removed."""
        try:
            return run_isolated(
                work, self.cancelled, self.settings.stage_soft_time_limit_s, on_progress
            )
        except (Stopped, StageTimeout, ChildDied, JobCancelled, SoftTimeLimitExceeded) as error:
            workspace.remove_partial(writes)
            if isinstance(error, Stopped):
                raise JobCancelled() from None
            raise

    def touch(self) -> None:
        with session_scope(self.url) as session:
            session.execute(
                update(Job)
                .where(Job.id == self.job_id, Job.generation == self.generation)
                .values(touched_at=utcnow(), phase="executing")
            )

    def touch_enqueued(self) -> None:
        """This task is done; the job's next steps wait in the queue."""
        with session_scope(self.url) as session:
            session.execute(
                update(Job)
                .where(Job.id == self.job_id, Job.generation == self.generation)
                .values(touched_at=utcnow(), phase="enqueued")
            )

    def progress(self, stage: str, fraction: float) -> None:
        if self.cancelled.is_set():
            raise JobCancelled()
        now = time.monotonic()
        if fraction < 1.0 and now - self._last_progress < self.settings.progress_interval_s:
            return  # throttle: at most one write per progress_interval_s
        self._last_progress = now
        with session_scope(self.url) as session:
            job = get_job(session, self.job_id)
            if job is None or job.generation != self.generation:
                return
            values = dict(job.stage_progress or {})
            values[stage] = round(float(fraction), 4)
            job.stage_progress = values
            job.progress = flow.overall_progress(values)
            job.touched_at = utcnow()

    def chunk_progress(self, fraction: float, n_chunks: int) -> None:
        """Progress inside one verification chunk: the stage is at least (chunks finished
        + this one's fraction) / chunks. Chunks run side by side, so each writes that lower
        bound and the stage's figure only ever rises."""
        if self.cancelled.is_set():
            raise JobCancelled()
        now = time.monotonic()
        if now - self._last_progress < self.settings.progress_interval_s:
            return
        self._last_progress = now
        with session_scope(self.url) as session:
            finished = session.execute(
                select(func.count())
                .select_from(VerifyChunk)
                .where(VerifyChunk.job_id == self.job_id, VerifyChunk.generation == self.generation)
            ).scalar_one()
            job = get_job(session, self.job_id)
            if job is None or job.generation != self.generation:
                return
            values = dict(job.stage_progress or {})
            estimate = round(min(1.0, (finished + fraction) / n_chunks), 4)
            if estimate <= values.get("verify", 0.0):
                return
            values["verify"] = estimate
            job.stage_progress = values
            job.progress = flow.overall_progress(values)
            job.touched_at = utcnow()

    def stage_done(self, stage: str, seconds: float, count: int, **extra: float) -> None:
        with session_scope(self.url) as session:
            job = get_job(session, self.job_id)
            if job is None or job.generation != self.generation:
                raise JobCancelled()
            timings = dict(job.timings or {})
            timings[stage] = {"seconds": round(seconds, 4), "count": int(count)}
            timings[stage].update({k: round(v, 4) for k, v in extra.items()})
            job.timings = timings
            values = dict(job.stage_progress or {})
            values[stage] = 1.0
            job.stage_progress = values
            job.progress = flow.overall_progress(values)
            job.phase = "enqueued"
            job.touched_at = utcnow()
            wall = extra.get("wall_seconds", seconds)
            session.add(StageRun(job_id=self.job_id, stage=stage, seconds=wall))

    def fail(self, code: str, message: str) -> None:
        log.warning("job %s failed in %s: %s: %s", self.job_id, self.stage, code, message)
        self._finish(JobState.FAILED, code=code, message=message, stage=self.stage)

    def succeed(self) -> None:
        self._finish(JobState.SUCCEEDED)

    def _finish(self, state: JobState, **error: str | None) -> None:
        with session_scope(self.url) as session:
            moved = transitions.finish(
                session, self.settings, self.job_id, state, generation=self.generation, **error
            )
        if moved.notify:
            flow.queue_webhook(self.settings, self.job_id)


def preload(workspace: pipeline.Workspace) -> None:
    """Load verification's inputs in this process, so that each chunk's child process
    inherits them instead of reading them again (consecutive chunks of a job on one
    process read them once)."""
    bevs = workspace.load("bev")
    for pano_id in bevs:
        bevs[pano_id]
    workspace.load("layout")
    workspace.load("hypotheses")


def _options(run: StepRun):  # noqa: ANN202
    from pipeline.options import ReconstructOptions

    return ReconstructOptions.model_validate(run.options)


def _handle_error(task, run: StepRun, error: BaseException) -> str:  # noqa: ANN001
    from pipeline.data import ModelError, StateError, TourError

    if isinstance(error, JobCancelled):
        return "cancelled"
    if isinstance(error, StateError):
        # the server's files, not the upload: saved by another panoplan version, or damaged
        log.error("job %s: unreadable stage result: %s", run.job_id, error)
        run.fail(
            "stale_state",
            "the job's saved stage results cannot be read by this panoplan version; "
            "restart the job with from_scratch",
        )
        return "failed"
    if isinstance(error, TourError):
        # the caller knows its files by their names in the tour, not by the server's paths
        paths = flow.job_paths(run.settings, run.job_id)
        message = str(error)
        for folder in (paths.tour, paths.out, paths.root):
            message = message.replace(f"{folder}/", "").replace(str(folder), "the tour")
        run.fail("invalid_tour", message)
        return "failed"
    if isinstance(error, ModelError):
        # the deployment's fault, not the upload's: the message names the model file
        log.error("job %s: model unavailable: %s", run.job_id, error)
        run.fail("model_unavailable", f"server error: {error}")
        return "failed"
    if isinstance(error, SoftTimeLimitExceeded | StageTimeout):
        run.fail(
            "stage_timeout",
            f"stage {run.stage} ran past its time limit of "
            f"{run.settings.stage_soft_time_limit_s} s (PANOPLAN_STAGE_SOFT_TIME_LIMIT_S)",
        )
        return "failed"
    if isinstance(error, TRANSIENT) and task.request.retries < run.settings.task_retries:
        log.warning("job %s: transient error in %s, retrying: %s", run.job_id, run.stage, error)
        raise task.retry(exc=error, countdown=2**task.request.retries)
    log.exception("job %s: stage %s failed", run.job_id, run.stage, exc_info=error)
    run.fail("stage_error", f"{run.stage}: {type(error).__name__}: {error}")
    return "failed"


@celery_app.task(name="panoplan.stage", bind=True)
def stage_task(self, job_id: str, generation: int, token: str, stage: str) -> str:  # noqa: ANN001
    settings = get_settings()
    run = StepRun(settings, job_id, generation, token, stage)
    if not run.begin():
        return "dropped"
    try:
        paths = flow.job_paths(settings, job_id)
        workspace = flow.cached_workspace(paths.out)
        if stage == "verify" and not workspace.done("verify"):
            # a job restarted at verify: fan it out, as after the hypotheses stage
            flow.fan_out_verify(settings, job_id, generation, len(workspace.load("hypotheses")))
            return "fanned out"
        with run.watch():
            if workspace.done(stage):
                seconds, count = 0.0, None  # finished before a crash; keep its timing
            else:
                options = _options(run)
                result = run.isolated(
                    lambda report: pipeline.run_stage(
                        stage, paths.tour, workspace, options, report
                    ),
                    run.progress,
                    workspace,
                    stage,
                )
                seconds, count = result.seconds, result.count
        if count is None:
            count = _known_count(run, workspace, stage)
        run.stage_done(stage, seconds, count)
        if stage == "export":
            run.succeed()
        elif stage == "hypotheses":
            flow.fan_out_verify(settings, job_id, generation, count)
        else:
            flow.dispatch(settings, job_id, generation)
        return "done"
    except BaseException as error:  # noqa: BLE001 - sorted by _handle_error
        if not isinstance(error, Exception | JobCancelled | SoftTimeLimitExceeded):
            raise
        return _handle_error(self, run, error)


def _known_count(run: StepRun, workspace, stage: str) -> int:  # noqa: ANN001
    with session_scope(run.url) as session:
        job = get_job(session, run.job_id)
        known = (job.timings or {}).get(stage, {}).get("count") if job else None
    if known is not None:
        return int(known)
    value = workspace.load(stage)
    try:
        return len(value)
    except TypeError:
        return 0


@celery_app.task(name="panoplan.verify_chunk", bind=True)
def verify_chunk_task(  # noqa: ANN001
    self, job_id: str, generation: int, token: str, chunk: int, n_chunks: int
) -> str:
    settings = get_settings()
    run = StepRun(settings, job_id, generation, token, "verify")
    if not run.begin():
        return "dropped"
    try:
        paths = flow.job_paths(settings, job_id)
        workspace = flow.cached_workspace(paths.out)
        name = f"verify.chunk-{chunk:04d}-of-{n_chunks:04d}"
        start = time.perf_counter()
        started = utcnow()
        with run.watch():
            count = 0
            if not workspace.done(name) and not workspace.done("verify"):
                options = _options(run)
                preload(workspace)
                count = run.isolated(
                    lambda report: pipeline.verify_chunk(
                        paths.tour, workspace, options, chunk, n_chunks, report
                    ),
                    lambda fraction: run.chunk_progress(fraction, n_chunks),
                    workspace,
                    name,
                )
        seconds = time.perf_counter() - start
        done, must_join = flow.record_chunk(
            settings, job_id, generation, chunk, n_chunks, count, seconds, started
        )
        if must_join:
            _join(run, workspace, n_chunks)
        else:
            run.touch_enqueued()
        return "done"
    except BaseException as error:  # noqa: BLE001
        if not isinstance(error, Exception | JobCancelled | SoftTimeLimitExceeded):
            raise
        return _handle_error(self, run, error)


def _join(run: StepRun, workspace, n_chunks: int) -> None:  # noqa: ANN001
    seconds, wall = flow.chunk_seconds(run.settings, run.job_id, run.generation)
    if not workspace.done("verify"):
        result = pipeline.join_verify(workspace, n_chunks, seconds)
        count = result.count
    else:
        count = _known_count(run, workspace, "verify")
    run.stage_done("verify", seconds, count, wall_seconds=wall, chunks=n_chunks)
    flow.dispatch(run.settings, run.job_id, run.generation)


@celery_app.task(name="panoplan.join_verify", bind=True)
def join_verify_task(self, job_id: str, generation: int, token: str, n_chunks: int) -> str:  # noqa: ANN001
    """Only sent by a re-dispatch: every chunk counted but the join never finished."""
    settings = get_settings()
    run = StepRun(settings, job_id, generation, token, "verify")
    if not run.begin():
        return "dropped"
    try:
        workspace = pipeline.Workspace(flow.job_paths(settings, job_id).out)
        _join(run, workspace, n_chunks)
        return "done"
    except Exception as error:  # noqa: BLE001
        return _handle_error(self, run, error)


@celery_app.task(name="panoplan.webhook", bind=True, max_retries=None)
def webhook_task(self, job_id: str) -> str:  # noqa: ANN001
    """POST the ended job's record to its webhook, retried with exponential back-off."""
    import httpx

    from core.jobs import job_view
    from core.webhooks import webhook_problem

    settings = get_settings()
    url = settings.resolved_database_url
    with session_scope(url) as session:
        job = get_job(session, job_id)
        if job is None or not job.webhook or job.webhook_delivered_at is not None:
            return "nothing to do"
        payload = {"event": f"job.{job.state}", "job": job_view(job, settings)}
        target = job.webhook
        job.webhook_attempts = (job.webhook_attempts or 0) + 1
        attempts = job.webhook_attempts
    # checked again: the name may resolve elsewhere now than when the job was created
    error = webhook_problem(target, settings.webhook_allow_private)
    try:
        if error is None:
            answer = httpx.post(
                target, json=payload, timeout=settings.webhook_timeout_s, follow_redirects=False
            )
            if answer.status_code >= 300:  # a redirect is not followed: not delivered
                error = f"HTTP {answer.status_code}"
    except httpx.HTTPError as failure:
        error = f"{type(failure).__name__}: {failure}"
    with session_scope(url) as session:
        job = get_job(session, job_id)
        if job is not None:
            job.webhook_error = error
            if error is None:
                job.webhook_delivered_at = utcnow()
    if error is None:
        return "delivered"
    if attempts > settings.webhook_retries:
        return "gave up"
    raise self.retry(countdown=settings.webhook_backoff_s * 2 ** (attempts - 1), max_retries=None)


# --- worker process: heartbeat and reconciler -------------------------------------------

_beat_stop = threading.Event()


def _beat_loop(settings: Settings, hostname: str, processes: int) -> None:
    last_reconcile = 0.0
    while not _beat_stop.is_set():
        try:
            with session_scope(settings.resolved_database_url) as session:
                beat = session.get(WorkerBeat, hostname)
                if beat is None:
                    session.add(
                        WorkerBeat(
                            hostname=hostname,
                            seen_at=utcnow(),
                            pid=os.getpid(),
                            processes=processes,
                        )
                    )
                else:
                    beat.seen_at = utcnow()
                    beat.processes = processes
            if time.monotonic() - last_reconcile >= settings.reconcile_interval_s:
                last_reconcile = time.monotonic()
                flow.reconcile(settings)
        except Exception as error:  # noqa: BLE001 - keep beating through outages
            log.warning("heartbeat/reconcile: %s", error)
        _beat_stop.wait(min(settings.worker_heartbeat_s, settings.reconcile_interval_s))


@signals.worker_ready.connect
def _start_beat(sender=None, **_kwargs) -> None:  # noqa: ANN001
    settings = get_settings()
    hostname = getattr(sender, "hostname", None) or socket.gethostname()
    controller = getattr(sender, "controller", None)
    processes = int(getattr(controller, "concurrency", 1) or 1)
    _beat_stop.clear()
    thread = threading.Thread(target=_beat_loop, args=(settings, hostname, processes), daemon=True)
    thread.start()


@signals.worker_shutdown.connect
def _stop_beat(**_kwargs) -> None:
    _beat_stop.set()
