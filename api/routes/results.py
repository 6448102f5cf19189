"""Results of a finished job: its output files, paginated alignments, alignment previews."""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import cv2
import numpy as np
from fastapi import APIRouter, Query
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict

from api.deps import JobDep, SettingsDep
from api.errors import ApiError
from api.responses import Alignment, AlignmentPage, ModelLayoutList, error_responses
from core import flow
from core.config import Settings
from core.db import Job, JobState
from pipeline.bev import hypothesis_preview
from pipeline.export import WGS84_FILE, review_order
from pipeline.files import atomic_write_json, file_lock
from pipeline.layout_model import LAYOUTS_DIR

router = APIRouter(
    prefix="/v1/jobs",
    tags=["results"],
    responses=error_responses(400, 401, 404, 409, 410, 422, 500),
)

MEDIA_TYPES = {
    "floorplan.geojson": "application/geo+json",
    "floorplan.png": "image/png",
    "floorplan.svg": "image/svg+xml",
    "floorplan.pdf": "application/pdf",
    "floorplan.dxf": "image/vnd.dxf",
    "floorplan_debug.png": "image/png",
    WGS84_FILE: "application/geo+json",
    "report.json": "application/json",
    "alignments.json": "application/json",
}


def result_path(job: Job, settings: Settings, name: str) -> Path:
    if job.files_removed_at is not None:
        raise ApiError(
            410,
            "files_removed",
            f"the job's files were removed at {job.files_removed_at.isoformat()}Z "
            f"after the retention time of {settings.retention_s} s",
        )
    if job.state != JobState.SUCCEEDED:
        raise ApiError(
            409,
            "not_ready",
            f"results exist once the job has succeeded; it is {job.state}",
            {"state": job.state},
        )
    path = flow.job_paths(settings, job.id).out / name
    if not path.is_file():
        raise ApiError(404, "not_found", f"{name} is missing from the job's results")
    return path


def file_snapshot(path: Path, media_type: str) -> Response:
    """The file as it is now, read whole through one open handle: a re-solve replaces a
    job's outputs (atomically) while annotators read them, and a response that takes its
    length from one version and its bytes from the next is cut off mid-body."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ApiError(404, "not_found", f"{path.name} is missing from the job's results") from None
    return Response(content=data, media_type=media_type)


def _file_route(name: str):  # noqa: ANN202
    def route(job: JobDep, settings: SettingsDep) -> Response:
        return file_snapshot(result_path(job, settings, name), MEDIA_TYPES[name])

    route.__name__ = f"get_{name.replace('.', '_')}"
    return route


for _name in MEDIA_TYPES:
    router.add_api_route(
        f"/{{job_id}}/{_name}",
        _file_route(_name),
        methods=["GET"],
        summary=f"Download {_name}",
        response_class=Response,
        responses={200: {"content": {MEDIA_TYPES[_name]: {}}, "description": "The file."}},
    )


@router.get(
    "/{job_id}/model_layouts",
    summary="The layout model's room layouts of the job's panos (HorizonNet format)",
    response_model=None,
    responses={200: {"model": ModelLayoutList}},
)
def list_model_layouts(job: JobDep, settings: SettingsDep) -> dict[str, Any]:
    """The files ``panoplan layout`` writes, one per pano; empty when the tour brought its own
    layouts. Each reads back with ``layouts: horizon_net``."""
    folder = result_path(job, settings, "report.json").parent / LAYOUTS_DIR
    names = sorted(p.name for p in folder.glob("*.json")) if folder.is_dir() else []
    return {"items": [{"name": n, "url": f"/v1/jobs/{job.id}/model_layouts/{n}"} for n in names]}


@router.get(
    "/{job_id}/model_layouts/{filename}",
    summary="One pano's layout by the layout model",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}, "description": "The layout file."}},
)
def get_model_layout(filename: str, job: JobDep, settings: SettingsDep) -> Response:
    folder = result_path(job, settings, "report.json").parent / LAYOUTS_DIR
    path = folder / Path(filename).name
    if Path(filename).name != filename or path.suffix != ".json" or not path.is_file():
        raise ApiError(
            404,
            "not_found",
            f"{filename}: no such model layout; GET /v1/jobs/{job.id}/model_layouts lists them",
        )
    return file_snapshot(path, "application/json")


# Parsed alignments.json per (path, mtime): annotators page through it many times.
_cache: dict[str, tuple[float, list[dict]]] = {}


def load_alignments(path: Path) -> list[dict]:
    mtime = path.stat().st_mtime
    hit = _cache.get(str(path))
    if hit and hit[0] == mtime:
        return hit[1]
    items = json.loads(path.read_text())
    if len(_cache) > 64:
        _cache.clear()
    _cache[str(path)] = (mtime, items)
    return items


THUMBNAIL_WIDTH = 320


@router.get(
    "/{job_id}/thumbnails/{pano_id}.jpg",
    summary="A small JPEG of one of the job's panoramas (320 x 160), for review tools",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "The thumbnail."}},
)
def pano_thumbnail(pano_id: str, job: JobDep, settings: SettingsDep) -> Response:
    folder = flow.job_paths(settings, job.id).tour / "panos"
    found = [
        path
        for path in (folder / f"{pano_id}{suffix}" for suffix in (".jpg", ".jpeg", ".png"))
        if Path(pano_id).name == pano_id and path.is_file()
    ]
    if not found:
        raise ApiError(404, "not_found", f"{pano_id}: no such pano in this job")
    # a reduced decode: an eighth of the pixels' memory, enough for a thumbnail
    image = cv2.imread(str(found[0]), cv2.IMREAD_REDUCED_COLOR_4)
    if image is None:
        raise ApiError(409, "undecodable_image", f"{found[0].name}: cannot be decoded")
    size = (THUMBNAIL_WIDTH, THUMBNAIL_WIDTH // 2)
    ok, jpeg = cv2.imencode(".jpg", cv2.resize(image, size, interpolation=cv2.INTER_AREA))
    if not ok:
        raise ApiError(500, "internal_error", "the thumbnail could not be encoded")
    return Response(
        jpeg.tobytes(), media_type="image/jpeg", headers={"Cache-Control": "private, max-age=3600"}
    )


@router.get(
    "/{job_id}/alignments",
    summary="Alignment hypotheses, filtered and paginated",
    response_model=None,
    responses={200: {"model": AlignmentPage}},
)
def list_alignments(
    job: JobDep,
    settings: SettingsDep,
    pano: Annotated[str | None, Query(description="Only pairs with this pano_id.")] = None,
    min_score: Annotated[float | None, Query(ge=0.0, le=1.0)] = None,
    accepted: Annotated[
        bool | None, Query(description="Only (not) used by the pose graph.")
    ] = None,
    decided: Annotated[
        bool | None, Query(description="Only alignments with (without) an annotator's decision.")
    ] = None,
    order: Annotated[
        Literal["score", "review"],
        Query(
            description="score: best first. review: what to review first (taking turns, "
            "those the floor used, most doubtful first, and those that would join a group "
            "left apart at a place the floor allows, by `join_rank`; then the rest, best "
            "first); each item's `impact` says how many panos its decision would move."
        ),
    ] = "score",
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
) -> dict[str, Any]:
    items = load_alignments(result_path(job, settings, "alignments.json"))
    if order == "review":
        items = review_order(items)
    if decided is not None:
        items = [a for a in items if (a.get("decision") is not None) == decided]
    if pano is not None:
        items = [a for a in items if pano in (a.get("pano_a"), a.get("pano_b"))]
    if min_score is not None:
        items = [a for a in items if float(a.get("score", 0.0)) >= min_score]
    if accepted is not None:
        items = [a for a in items if bool(a.get("accepted")) == accepted]
    start = _decode_cursor(cursor) if cursor else 0
    page = items[start : start + limit]
    end = start + len(page)
    next_cursor = _encode_cursor(end) if end < len(items) else None
    return {"items": page, "total": len(items), "next_cursor": next_cursor}


def _encode_cursor(offset: int) -> str:
    return base64.urlsafe_b64encode(f"o:{offset}".encode()).decode()


def _decode_cursor(cursor: str) -> int:
    try:
        text = base64.urlsafe_b64decode(cursor.encode()).decode()
        if not text.startswith("o:"):
            raise ValueError(text)
        return max(0, int(text[2:]))
    except Exception:  # noqa: BLE001
        raise ApiError(422, "invalid_cursor", "cursor: pass next_cursor unchanged") from None


@router.get(
    "/{job_id}/alignments/{aid}/preview.png",
    summary="Aligned floor and ceiling BEVs of both panos, blended, matched W/D/O marked",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}, "description": "The preview."}},
)
def alignment_preview(aid: str, job: JobDep, settings: SettingsDep) -> Response:
    items = load_alignments(result_path(job, settings, "alignments.json"))
    match = next((a for a in items if str(a.get("id")) == aid), None)
    if match is None:
        raise ApiError(404, "not_found", f"no alignment {aid!r} in this job")
    image = _render_preview(job, settings, match)
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise ApiError(500, "internal_error", "the preview could not be encoded as PNG")
    return Response(png.tobytes(), media_type="image/png")


def _render_preview(job: Job, settings: Settings, match: dict) -> np.ndarray:
    workspace = flow.cached_workspace(flow.job_paths(settings, job.id).out)
    if not all(workspace.done(name) for name in ("layout", "bev", "hypotheses")):
        raise ApiError(
            409,
            "preview_unavailable",
            "the job's stage outputs (BEV views) are gone; restart it from scratch to preview",
        )
    tour = workspace.load("layout")
    bevs = workspace.load("bev")
    layouts = getattr(tour, "layouts", None)
    if not isinstance(bevs, Mapping) or layouts is None:
        raise ApiError(409, "preview_unavailable", "this job's stage outputs hold no BEV views")
    a, b = match["pano_a"], match["pano_b"]
    hypotheses = workspace.load("hypotheses")
    index = _hypothesis_index(str(match["id"]))
    if index is not None and index < len(hypotheses):
        aTb = np.asarray(hypotheses.aTb[index], dtype=np.float64)  # exact, not the rounded JSON
    else:
        pose = match["relative_pose"]
        aTb = np.array([pose["x"], pose["y"], np.deg2rad(pose["yaw_deg"])])
    wdos_a, wdos_b = layouts[a].wdos, layouts[b].wdos
    wdo_a = wdos_a[match["wdo_a"]] if 0 <= match["wdo_a"] < len(wdos_a) else None
    wdo_b = wdos_b[match["wdo_b"]] if 0 <= match["wdo_b"] < len(wdos_b) else None
    caption = f"{match.get('wdo_type', '')}, score {float(match.get('score', 0.0)):.3f}"
    return hypothesis_preview(bevs[a], bevs[b], aTb, wdo_a, wdo_b, (a, b), caption)


def _hypothesis_index(aid: str) -> int | None:
    return int(aid[1:]) if aid.startswith("h") and aid[1:].isdigit() else None


class Decision(BaseModel):
    """An annotator's word on one alignment; null takes it back."""

    model_config = ConfigDict(extra="forbid")
    decision: Literal["accept", "reject"] | None


@router.patch(
    "/{job_id}/alignments/{aid}",
    summary="Record an annotator's accept / reject",
    response_model=None,
    responses={200: {"model": Alignment}},
)
def decide_alignment(
    aid: str, body: Decision, job: JobDep, settings: SettingsDep
) -> dict[str, Any]:
    path = result_path(job, settings, "alignments.json")
    with file_lock(path.with_name(f".{path.name}.lock")):
        items = json.loads(path.read_text())
        match = next((a for a in items if str(a.get("id")) == aid), None)
        if match is None:
            raise ApiError(404, "not_found", f"no alignment {aid!r} in this job")
        match["decision"] = body.decision
        atomic_write_json(path, items)
    return match
