"""Removing the files of jobs past their published retention time (the record stays)."""

from __future__ import annotations

import datetime as dt
import shutil
import time

from sqlalchemy import select

from core import flow, transitions
from core.config import Settings
from core.db import Job, JobState, session_scope, utcnow

STAGING_MAX_AGE_S = 3600


def remove_stale_staging(settings: Settings) -> None:
    """Staging folders an interrupted upload (API killed mid-request) left behind."""
    if not settings.staging_dir.is_dir():
        return
    cutoff = time.time() - STAGING_MAX_AGE_S
    for folder in settings.staging_dir.iterdir():
        if folder.stat().st_mtime < cutoff:
            shutil.rmtree(folder, ignore_errors=True)


def expire_abandoned_uploads(settings: Settings) -> list[str]:
    """Incremental uploads never committed within ``upload_ttl_s`` fail as upload_expired
    and lose their files (each by compare-and-set: a commit at the same moment wins)."""
    now = utcnow()
    cutoff = now - dt.timedelta(seconds=settings.upload_ttl_s)
    expired, notify = [], []
    with session_scope(settings.resolved_database_url) as session:
        stale = session.execute(
            select(Job.id, Job.generation).where(
                Job.state == JobState.UPLOADING, Job.created_at <= cutoff
            )
        )
        for job_id, generation in stale.all():
            moved = transitions.expire_upload(session, settings, job_id, generation)
            if not moved.won:
                continue
            if moved.notify:
                notify.append(job_id)
            flow.remove_job_files(settings, job_id)
            expired.append(job_id)
    for job_id in notify:  # after the commit: the webhook reads the record
        flow.queue_webhook(settings, job_id)
    return expired


def remove_expired(settings: Settings) -> list[str]:
    remove_stale_staging(settings)
    expire_abandoned_uploads(settings)
    now = utcnow()
    with session_scope(settings.resolved_database_url) as session:
        jobs = (
            session.execute(
                select(Job).where(Job.expires_at <= now, Job.files_removed_at.is_(None))
            )
            .scalars()
            .all()
        )
        for job in jobs:
            flow.remove_job_files(settings, job.id)
            job.files_removed_at = now
        return [job.id for job in jobs]
