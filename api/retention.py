"""Removing the files of jobs past their published retention time (the record stays)."""

from __future__ import annotations

import shutil
import time

from sqlalchemy import select

from api.core.config import Settings
from api.db import Job, session_scope, utcnow
from worker import flow

STAGING_MAX_AGE_S = 3600


def remove_stale_staging(settings: Settings) -> None:
    """Staging folders an interrupted upload (API killed mid-request) left behind."""
    if not settings.staging_dir.is_dir():
        return
    cutoff = time.time() - STAGING_MAX_AGE_S
    for folder in settings.staging_dir.iterdir():
        if folder.stat().st_mtime < cutoff:
            shutil.rmtree(folder, ignore_errors=True)


def remove_expired(settings: Settings) -> list[str]:
    remove_stale_staging(settings)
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
