"""What the API answers, as pydantic models: the OpenAPI document states every answer's
schema and the one error shape the service sends (``{"error": {...}}``, never FastAPI's
``detail``). The routes build plain dicts (``core.jobs.job_view``); these models describe
them, and the schemathesis suite checks that the answers conform.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class _Open(BaseModel):
    # answers may grow new fields (docs/outputs.md: fields are added, never removed)
    model_config = ConfigDict(extra="allow")


class ErrorDetail(BaseModel):
    code: str = Field(description="Stable machine-readable code, e.g. not_found, invalid_layout.")
    message: str = Field(description="What went wrong and what to do, naming the file or field.")
    details: Any = Field(None, description="Per-field problems, limits or the job's state.")


class ErrorBody(BaseModel):
    error: ErrorDetail


def error_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries with the error body for the given statuses."""
    meaning = {
        400: "Malformed request.",
        401: "Missing or unknown API key.",
        403: "The key may not do this.",
        404: "No such job (or it belongs to another key), file or alignment.",
        409: "The job is not in a state that allows this.",
        410: "The job's files were removed after its retention time.",
        413: "Over a size limit.",
        415: "Not a supported file type.",
        422: "Invalid options, fields, layouts or images; the message names which.",
        429: "Over the per-key quota of active jobs.",
        500: "A server error; the message names only its kind.",
        503: "Not ready (GET /readyz).",
        507: "The server has no room for the upload now.",
    }
    return {s: {"model": ErrorBody, "description": meaning.get(s, "Error.")} for s in statuses}


class StageView(_Open):
    state: str = Field(description="pending, running or done")
    progress: float = Field(ge=0, le=1)
    seconds: float | None
    count: int | None


class JobError(_Open):
    code: str
    message: str | None
    stage: str | None


class WebhookView(_Open):
    url: str
    attempts: int | None
    delivered_at: str | None
    error: str | None


class JobRecord(_Open):
    id: str
    state: str = Field(description="uploading, queued, running, succeeded, failed or cancelled")
    stage: str | None
    generation: int = Field(description="How many times the job was restarted.")
    progress: float = Field(ge=0, le=1)
    stages: dict[str, StageView]
    error: JobError | None
    quality: dict[str, Any] | None = Field(description="The floorplan's quality verdict.")
    options: dict[str, Any]
    upload: str | None
    created_at: str | None
    committed_at: str | None
    started_at: str | None
    finished_at: str | None
    retention_seconds: int
    expires_at: str | None
    files_removed: bool
    webhook: WebhookView | None
    links: dict[str, str]


class JobPage(_Open):
    jobs: list[JobRecord]
    next_cursor: str | None


class UploadedPano(_Open):
    name: str
    bytes: int
    sha256: str
    width: int
    height: int
    replaced: bool


class UploadedLayout(_Open):
    name: str
    path: str
    bytes: int
    sha256: str


class PanoListing(_Open):
    panos: list[dict[str, Any]]
    layouts: list[dict[str, Any]]
    count: int
    bytes: int
    limits: dict[str, Any]


class Alignment(_Open):
    id: str
    pano_a: str
    pano_b: str
    wdo_type: str
    wdo_a: int
    wdo_b: int
    rotation_case: int
    relative_pose: dict[str, float]
    score: float
    accepted: bool
    decision: str | None


class AlignmentPage(_Open):
    items: list[Alignment]
    total: int
    next_cursor: str | None


class ModelLayoutList(_Open):
    items: list[dict[str, str]]


class Health(_Open):
    status: str
