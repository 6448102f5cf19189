"""Removing the files of jobs past their published retention time (the record stays)."""

from __future__ import annotations

from sqlalchemy import select

from api.core.config import Settings
from api.db import Job, session_scope, utcnow
from worker import flow


def remove_expired(settings: Settings) -> list[str]:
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
