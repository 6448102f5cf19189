"""The job record as clients see it: what ``GET /v1/jobs/{id}`` answers and what a
webhook posts (``api.responses.JobRecord`` describes it)."""

from __future__ import annotations

import datetime as dt
import json
from typing import Any

from core.config import Settings
from core.db import Job, JobState
from core.flow import STAGES, job_paths
from pipeline.export import OUTPUT_FILES, WGS84_FILE


def iso(value: dt.datetime | None) -> str | None:
    return None if value is None else value.replace(tzinfo=dt.UTC).isoformat()


def job_links(job: Job) -> dict[str, str]:
    base = f"/v1/jobs/{job.id}"
    links = {"self": base, "cancel": f"{base}/cancel", "restart": f"{base}/restart"}
    if job.state == JobState.UPLOADING:
        links.update(panos=f"{base}/panos", commit=f"{base}/commit")
    if job.state == JobState.SUCCEEDED and job.files_removed_at is None:
        for name in OUTPUT_FILES:
            links[name] = f"{base}/{name}"
        if (job.options or {}).get("georef"):
            links[WGS84_FILE] = f"{base}/{WGS84_FILE}"
        links["alignments"] = f"{base}/alignments"
    return links


def job_view(job: Job, settings: Settings) -> dict[str, Any]:
    progress = job.stage_progress or {}
    timings = job.timings or {}
    stages = {}
    for stage in STAGES:
        fraction = float(progress.get(stage, 0.0))
        if stage in timings:
            state = "done"
        elif job.stage == stage and job.state == JobState.RUNNING:
            state = "running"
        else:
            state = "pending"
        stages[stage] = {
            "state": state,
            "progress": round(fraction, 4),
            "seconds": timings.get(stage, {}).get("seconds"),
            "count": timings.get(stage, {}).get("count"),
        }
        # e.g. verify's wall_seconds (first chunk start to join) and its number of chunks
        extra = {k: v for k, v in timings.get(stage, {}).items() if k not in ("seconds", "count")}
        stages[stage].update(extra)
    quality = None
    if job.state == JobState.SUCCEEDED and job.files_removed_at is None:
        # the floorplan's quality verdict, from the job's report (pipeline/quality.py)
        try:
            report = json.loads((job_paths(settings, job.id).out / "report.json").read_bytes())
            quality = report.get("quality")
        except (OSError, ValueError):
            quality = None
    error = None
    if job.error_code:
        error = {"code": job.error_code, "message": job.error_message, "stage": job.error_stage}
    return {
        "id": job.id,
        "state": job.state,
        "stage": job.stage,
        "generation": job.generation,
        "progress": round(float(job.progress or 0.0), 4),
        "stages": stages,
        "error": error,
        "quality": quality,
        "options": job.options,
        "upload": job.upload,
        "created_at": iso(job.created_at),
        "committed_at": iso(job.committed_at),
        "started_at": iso(job.started_at),
        "finished_at": iso(job.finished_at),
        "retention_seconds": settings.retention_s,
        "expires_at": iso(job.expires_at),
        "files_removed": job.files_removed_at is not None,
        "webhook": None
        if not job.webhook
        else {
            "url": job.webhook,
            "attempts": job.webhook_attempts,
            "delivered_at": iso(job.webhook_delivered_at),
            "error": job.webhook_error,
        },
        "links": job_links(job),
    }
