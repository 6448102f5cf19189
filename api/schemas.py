"""Request bodies of the API (what it answers: ``api.responses``, ``core.jobs``)."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, Field, HttpUrl


def iso(value: dt.datetime | None) -> str | None:
    return None if value is None else value.replace(tzinfo=dt.UTC).isoformat()


class IncrementalCreate(BaseModel):
    """Body of ``POST /v1/jobs`` (JSON) that opens an incremental upload."""

    model_config = {"extra": "forbid"}

    upload: Literal["incremental"]
    id: str | None = Field(None, description="Client-chosen job id, so a retried create is safe.")
    options: dict[str, Any] = Field(default_factory=dict)
    webhook: HttpUrl | None = None


class RestartBody(BaseModel):
    model_config = {"extra": "forbid"}

    from_scratch: bool = Field(False, description="Drop every stage output and start over.")
    apply_decisions: bool = Field(
        False,
        description="Re-solve a succeeded job with the annotators' accept / reject decisions "
        "(PATCH /alignments/{id}): rejected alignments are never pose-graph edges, accepted "
        "ones always are. Only the assembly, the pose graph, stitching and export run again.",
    )
