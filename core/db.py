"""Job records in a database through SQLAlchemy: SQLite by default, PostgreSQL in production.

The schema is versioned by Alembic (:mod:`core.migrations`); every process brings the
database to the newest version when it first opens it. The database, not the broker, is
the durable state: a job's state, stage, progress,
timings and errors live here, and so does the counter that joins the verification
chunks. Flushing the broker loses no job.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Iterator
from contextlib import contextmanager
from enum import StrEnum

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    create_engine,
    event,
    select,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

from core import migrations


class JobState(StrEnum):
    """A job's state. uploading (incremental, until commit) -> queued <-> running -> one of
    the final states; a final job may be restarted (queued again)."""

    UPLOADING = "uploading"
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


JOB_STATES = tuple(JobState)
ACTIVE_STATES = (JobState.QUEUED, JobState.RUNNING)
FINAL_STATES = (JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED)


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)


class Base(DeclarativeBase):
    pass


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    owner: Mapped[str] = mapped_column(String(128), index=True)
    state: Mapped[str] = mapped_column(String(16), index=True)
    upload: Mapped[str] = mapped_column(String(16))  # "oneshot" | "incremental"
    options: Mapped[dict] = mapped_column(JSON)
    webhook: Mapped[str | None] = mapped_column(Text, nullable=True)

    stage: Mapped[str | None] = mapped_column(String(32), nullable=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    stage_progress: Mapped[dict] = mapped_column(JSON, default=dict)
    timings: Mapped[dict] = mapped_column(JSON, default=dict)  # stage -> {seconds, count}

    error_code: Mapped[str | None] = mapped_column(String(64), nullable=True)
    error_message: Mapped[str | None] = mapped_column(Text, nullable=True)
    error_stage: Mapped[str | None] = mapped_column(String(32), nullable=True)

    # Bumped by cancel and restart: a task carrying an older generation drops itself.
    generation: Mapped[int] = mapped_column(Integer, default=0)
    # The token of the latest dispatch; a superseded message (after a re-dispatch) drops itself.
    dispatch_token: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # "enqueued" (a message waits in the broker) or "executing" (a task runs it).
    phase: Mapped[str | None] = mapped_column(String(16), nullable=True)
    touched_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True, index=True)
    redispatches: Mapped[int] = mapped_column(Integer, default=0)
    verify_chunks: Mapped[int | None] = mapped_column(Integer, nullable=True)
    verify_joiner: Mapped[int | None] = mapped_column(Integer, nullable=True)

    created_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow, index=True)
    committed_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    started_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    expires_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True, index=True)
    files_removed_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)

    webhook_sent: Mapped[bool] = mapped_column(Boolean, default=False)
    webhook_attempts: Mapped[int] = mapped_column(Integer, default=0)
    webhook_delivered_at: Mapped[dt.datetime | None] = mapped_column(DateTime, nullable=True)
    webhook_error: Mapped[str | None] = mapped_column(Text, nullable=True)


class VerifyChunk(Base):
    """One finished verification chunk; the primary key makes a chunk that runs twice count once."""

    __tablename__ = "verify_chunks"

    job_id: Mapped[str] = mapped_column(
        String(64), ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True
    )
    generation: Mapped[int] = mapped_column(Integer, primary_key=True)
    chunk: Mapped[int] = mapped_column(Integer, primary_key=True)
    n_chunks: Mapped[int] = mapped_column(Integer)
    count: Mapped[int] = mapped_column(Integer)
    seconds: Mapped[float] = mapped_column(Float)
    started_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    finished_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class StageRun(Base):
    """One finished stage (for the stage-duration metrics)."""

    __tablename__ = "stage_runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[str] = mapped_column(String(64), index=True)
    stage: Mapped[str] = mapped_column(String(32), index=True)
    seconds: Mapped[float] = mapped_column(Float)
    finished_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)


class WorkerBeat(Base):
    """A worker's last heartbeat, for /readyz (works on any broker)."""

    __tablename__ = "worker_beats"

    hostname: Mapped[str] = mapped_column(String(255), primary_key=True)
    seen_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow)
    pid: Mapped[int] = mapped_column(Integer)
    processes: Mapped[int] = mapped_column(Integer, default=1)  # its pool's size


#: One SQLite database file, several processes and threads: wait for locks, share connections.
SQLITE_CONNECT_ARGS = {"timeout": 30, "check_same_thread": False}

_engines: dict[tuple[int, str], Engine] = {}


def get_engine(url: str) -> Engine:
    """One engine per process and URL (a forked worker child must not share its parent's pool)."""
    key = (os.getpid(), url)
    engine = _engines.get(key)
    if engine is None:
        if url.startswith("sqlite"):
            engine = create_engine(url, connect_args=SQLITE_CONNECT_ARGS)

            @event.listens_for(engine, "connect")
            def _sqlite_pragmas(connection, _record) -> None:  # noqa: ANN001
                # Let SQLAlchemy, not the driver, open transactions (see _begin_immediate).
                connection.isolation_level = None
                cursor = connection.cursor()
                # WAL: the API reads while a worker writes; busy_timeout: wait, do not fail.
                cursor.execute("PRAGMA journal_mode=WAL")
                cursor.execute("PRAGMA busy_timeout=30000")
                cursor.execute("PRAGMA foreign_keys=ON")
                cursor.close()

            @event.listens_for(engine, "begin")
            def _begin_immediate(connection) -> None:  # noqa: ANN001
                # Why: a deferred transaction that reads and then writes fails at once
                # (SQLITE_BUSY) when another process wrote in between; IMMEDIATE waits instead.
                connection.exec_driver_sql("BEGIN IMMEDIATE")
        else:
            # No pre-ping (a round trip per checkout, a third of a poll's cost): a connection
            # that died with a database restart is dropped at its first error instead.
            engine = create_engine(url, pool_recycle=600, pool_size=8, max_overflow=16)
        migrations.upgrade(engine)  # the schema, in its newest version
        _engines[key] = engine
    return engine


_makers: dict[tuple[int, str], sessionmaker[Session]] = {}


def session_factory(url: str) -> sessionmaker[Session]:
    key = (os.getpid(), url)
    maker = _makers.get(key)
    if maker is None:
        maker = _makers[key] = sessionmaker(get_engine(url), expire_on_commit=False)
    return maker


_readers: dict[tuple[int, str], sessionmaker[Session]] = {}


def read_session(url: str) -> Session:
    """A session for reads only: no transaction to open and commit (two round trips fewer)."""
    key = (os.getpid(), url)
    maker = _readers.get(key)
    if maker is None:
        if url.startswith("sqlite"):
            # Deferred (plain) transactions: a read must not take the write lock.
            engine = create_engine(url, connect_args=SQLITE_CONNECT_ARGS)
            get_engine(url)  # the tables
        else:
            engine = get_engine(url).execution_options(isolation_level="AUTOCOMMIT")
        maker = _readers[key] = sessionmaker(engine, expire_on_commit=False)
    return maker()


@contextmanager
def session_scope(url: str) -> Iterator[Session]:
    session = session_factory(url)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def get_job(session: Session, job_id: str) -> Job | None:
    return session.execute(select(Job).where(Job.id == job_id)).scalar_one_or_none()
