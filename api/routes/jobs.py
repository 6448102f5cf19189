"""Jobs: create (one-shot or incremental), upload, commit, inspect, list, cancel, restart, delete."""

from __future__ import annotations

import base64
import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import TypeAdapter, ValidationError
from sqlalchemy import func, select
from sqlalchemy.orm import Session
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException

from api import uploads
from api.auth import Caller
from api.deps import CallerDep, JobDep, SessionDep, SettingsDep, current_caller
from api.errors import ApiError, not_found, validation_details, validation_message
from api.responses import (
    JobPage,
    JobRecord,
    PanoListing,
    UploadedLayout,
    UploadedPano,
    error_responses,
)
from api.schemas import IncrementalCreate, RestartBody
from core import flow, transitions
from core.config import Settings
from core.db import (
    ACTIVE_STATES,
    FINAL_STATES,
    JOB_STATES,
    Job,
    JobState,
    VerifyChunk,
    get_job,
    read_session,
)
from core.jobs import job_view
from core.webhooks import webhook_problem
from pipeline.export import OUTPUT_FILES, WGS84_FILE
from pipeline.files import atomic_write_bytes, file_lock

if TYPE_CHECKING:  # for annotations only; the routes import it where they run
    from pipeline.run import Workspace

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=error_responses(400, 401, 422, 500))

_url = TypeAdapter(str)


def parse_options(raw: Any) -> dict:
    """Validate job options with the pipeline's own model; 422 names the bad field."""
    from pipeline.options import ReconstructOptions

    if raw is None or raw == "":
        raw = {}
    if isinstance(raw, str):
        try:
            raw = json.loads(raw)
        except (json.JSONDecodeError, RecursionError) as error:
            problem = str(error) if isinstance(error, ValueError) else "nested too deeply"
            raise ApiError(
                422,
                "invalid_options",
                f"options: not JSON ({problem}); send an object such as "
                '{"layouts": "gt", "threshold": 0.9}',
                [{"field": "options", "problem": problem}],
            ) from None
    if not isinstance(raw, dict):
        raise ApiError(422, "invalid_options", "options: must be a JSON object")
    try:
        options = ReconstructOptions.model_validate(raw).model_dump(mode="json", exclude_unset=True)
    except ValidationError as error:
        details = validation_details(list(error.errors()), prefix="options.")
        raise ApiError(
            422, "invalid_options", validation_message(details) + " (see GET /v1/options)", details
        ) from None
    if options.get("model") is not None:
        options["model"] = _served_model(options["model"])
    return options


def _served_model(name: str) -> str:
    """A client names one of the server's models (models/<name>), never an arbitrary path."""
    from pipeline.verifiers import DEFAULT_MODEL

    folder = DEFAULT_MODEL.parent
    available = sorted(p.name for p in folder.glob("*.onnx")) if folder.is_dir() else []
    if Path(name).name != name or name not in available:
        raise ApiError(
            422,
            "invalid_options",
            f"options.model: {name!r} is not one of the server's models "
            f"({', '.join(available) or 'none installed'}); name a file in models/",
            [{"field": "options.model", "problem": "unknown model"}],
        )
    return str(folder / name)


def parse_webhook(raw: Any, settings: Settings) -> str | None:
    if raw in (None, ""):
        return None
    value = str(raw)
    problem = webhook_problem(value, settings.webhook_allow_private)
    if problem is not None:
        raise ApiError(
            422,
            "invalid_webhook",
            f"webhook: {problem}",
            [{"field": "webhook", "problem": problem}],
        )
    return value


def check_quota(session: Session, caller: Caller, settings: Settings) -> None:
    """429 where the caller already has ``max_active_jobs_per_key`` jobs uploading, queued
    or running (no limit by default)."""
    limit = settings.max_active_jobs_per_key
    if limit is None:
        return
    active = session.execute(
        select(func.count())
        .select_from(Job)
        .where(Job.owner == caller.name, Job.state.in_((JobState.UPLOADING, *ACTIVE_STATES)))
    ).scalar_one()
    if active >= limit:
        raise ApiError(
            429,
            "quota_exceeded",
            f"this key has {active} jobs uploading, queued or running, the most allowed "
            f"(PANOPLAN_MAX_ACTIVE_JOBS_PER_KEY={limit}); wait for one to end",
            {"active": active, "limit": limit},
        )


def new_job_id(
    session: Session, caller: Caller, requested: str | None, settings: Settings
) -> tuple[str, Job | None]:
    """A fresh id, or the client's own; the caller's existing job of that id makes the retry
    safe (and is answered whatever the quota)."""
    if requested is None:
        check_quota(session, caller, settings)
        return uuid.uuid4().hex, None
    if not uploads.JOB_ID.match(requested):
        raise ApiError(
            422,
            "invalid_id",
            "id: use 1-64 letters, digits, '_' or '-', starting with a letter or digit",
            [{"field": "id", "problem": "bad characters or length"}],
        )
    existing = get_job(session, requested)
    if existing is None:
        check_quota(session, caller, settings)
        return requested, None
    if existing.owner == caller.name:
        return requested, existing
    raise ApiError(409, "id_taken", f"job id {requested!r} is taken; choose another")


def _accepted(job: Job, settings: Settings, status: int) -> JSONResponse:
    return JSONResponse(
        job_view(job, settings), status_code=status, headers={"Location": f"/v1/jobs/{job.id}"}
    )


_ONE_SHOT_DOC = {
    "requestBody": {
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {
                        "panos": {"type": "array", "items": {"type": "string", "format": "binary"}},
                        "layouts": {
                            "type": "array",
                            "items": {"type": "string", "format": "binary"},
                        },
                        "tour": {"type": "string", "format": "binary"},
                        "options": {"type": "string", "description": "JSON object"},
                        "webhook": {"type": "string"},
                        "id": {"type": "string"},
                    },
                }
            },
            "application/json": {"schema": IncrementalCreate.model_json_schema()},
        }
    }
}


@router.post(
    "",
    status_code=202,
    openapi_extra=_ONE_SHOT_DOC,
    summary="Create a job",
    response_model=None,
    responses={
        200: {"model": JobRecord, "description": "A retried create: the job of that id."},
        201: {"model": JobRecord, "description": "An incremental upload, opened."},
        202: {"model": JobRecord, "description": "Accepted and queued."},
        **error_responses(413, 415, 429, 507),
    },
)
async def create_job(
    request: Request,
    caller: CallerDep,
    settings: SettingsDep,
    session: SessionDep,
) -> JSONResponse:
    """Multipart (panos / layouts / tour zip + options) answers 202 and queues the job;
    JSON ``{"upload": "incremental"}`` answers 201 and waits for PUTs and a commit."""
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("application/json"):
        return await _create_incremental(request, caller, settings, session)
    if not content_type.startswith("multipart/form-data"):
        raise ApiError(
            415,
            "unsupported_media_type",
            "send multipart/form-data (panos, layouts or tour, options) or "
            'application/json {"upload": "incremental"}',
        )
    length = request.headers.get("content-length")
    if length is None:
        raise ApiError(411, "length_required", "send a Content-Length with the upload")
    if int(length) > settings.max_upload_bytes:
        raise ApiError(
            413,
            "upload_too_large",
            f"the upload is {length} bytes, over the limit of {settings.max_upload_bytes} "
            "(PANOPLAN_MAX_UPLOAD_BYTES); send fewer or smaller images, or upload incrementally",
        )
    try:
        form = await request.form(
            max_files=settings.max_panos + settings.max_layouts + 2, max_fields=16
        )
    except StarletteHTTPException as error:
        if "Too many files" in str(error.detail):
            raise uploads.too_many_panos(settings, settings.max_panos + 1) from None
        raise ApiError(
            400, "bad_request", f"the multipart body cannot be read: {error.detail}"
        ) from None
    try:
        options = parse_options(form.get("options"))
        webhook = await run_in_threadpool(parse_webhook, form.get("webhook"), settings)
        # database calls run in the thread pool: the event loop serves the others meanwhile
        job_id, existing = await run_in_threadpool(
            new_job_id, session, caller, _text(form.get("id")), settings
        )
        if existing is not None:
            return _accepted(existing, settings, 200)
        panos = [f for f in form.getlist("panos") if isinstance(f, UploadFile)]
        layouts = [f for f in form.getlist("layouts") if isinstance(f, UploadFile)]
        tour = form.get("tour")
        if panos and isinstance(tour, UploadFile):
            raise ApiError(
                422, "invalid_request", "send either panos (and layouts) or one tour zip"
            )
        if not panos and not isinstance(tour, UploadFile):
            raise ApiError(
                422,
                "no_panos",
                "no panoramas: send them as repeated `panos` fields or one `tour` zip",
            )
        staging = uploads.Staging(settings)
        try:
            if isinstance(tour, UploadFile):
                await run_in_threadpool(_unzip, tour, staging, settings)
            else:
                await run_in_threadpool(_store_files, panos, layouts, staging, settings)
            _check_tour(staging.root, options)
            paths = flow.job_paths(settings, job_id)
            await run_in_threadpool(staging.move_to, paths.tour)
        except BaseException:
            staging.discard()
            raise
    finally:
        await form.close()
    job = transitions.new_job(job_id, caller.name, "oneshot", options, webhook)
    await run_in_threadpool(_save_and_dispatch, session, job, settings)
    return _accepted(job, settings, 202)


def _save_and_dispatch(session: Session, job: Job, settings: Settings) -> None:
    """Commit a new one-shot job and queue its first stage (its files are in place)."""
    session.add(job)
    try:
        session.commit()
    except Exception:
        session.rollback()
        flow.remove_job_files(settings, job.id)
        raise
    flow.dispatch(settings, job.id)
    session.refresh(job)


def _text(value: Any) -> str | None:
    return value if isinstance(value, str) and value else None


def _unzip(tour: UploadFile, staging: uploads.Staging, settings: Settings) -> None:
    tour.file.seek(0)
    with tempfile.NamedTemporaryFile(dir=staging.root, suffix=".zip", delete=False) as handle:
        shutil.copyfileobj(tour.file, handle)
        name = handle.name
    try:
        uploads.extract_tour_zip(Path(name), staging, settings)
    finally:
        os.unlink(name)


def _store_files(
    panos: list[UploadFile], layouts: list[UploadFile], staging: uploads.Staging, settings: Settings
) -> None:
    if len(panos) > settings.max_panos:
        raise uploads.too_many_panos(settings, len(panos))
    names = []
    for upload in panos:
        name = uploads.check_pano_name(Path(upload.filename or "").name)
        data = upload.file.read(settings.max_image_bytes + 1)
        uploads.check_image(data, name, settings)
        names.append(name)
        staging.write(f"panos/{name}", data)
    clashes = uploads.duplicate_stems(names)
    if clashes:
        raise ApiError(
            422, "duplicate_pano", f"two panos share a name: {', '.join(clashes)}", clashes
        )
    for upload in layouts:
        name = Path(upload.filename or "").name
        data = upload.file.read(settings.max_layout_bytes + 1)
        staging.write(uploads.check_layout(data, name, settings), data)


def _check_tour(tour_dir: Path, options: dict) -> None:
    """Cheap checks before queueing; the layout stage checks the rest (TourError)."""
    panos = [
        p for p in (tour_dir / "panos").glob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png")
    ]
    if not panos:
        raise ApiError(422, "no_panos", "the tour has no panoramas in panos/")
    layouts = options.get("layouts", "auto")
    if layouts == "gt" and not (tour_dir / uploads.ZIND_NAME).is_file():
        raise ApiError(
            422,
            "missing_layouts",
            'layouts "gt" needs zind_data.json: send it as a `layouts` file, or leave layouts '
            'at "auto" (the layout model reads each room from its panorama)',
        )
    if layouts == "horizon_net":
        missing = [
            p.name for p in panos if not (tour_dir / "horizon_net" / f"{p.stem}.json").is_file()
        ]
        if missing:
            raise ApiError(
                422,
                "missing_layouts",
                f'layouts "horizon_net" needs a <stem>.json per pano; missing for: '
                f"{', '.join(sorted(missing)[:10])}",
                sorted(missing),
            )


async def _create_incremental(
    request: Request, caller: Caller, settings: Settings, session: Session
) -> JSONResponse:
    try:
        body = await request.json()
    except Exception:  # noqa: BLE001
        raise ApiError(422, "invalid_request", "the body is not JSON") from None
    if not isinstance(body, dict):
        raise ApiError(422, "invalid_request", "the body must be a JSON object")
    options = parse_options(body.get("options"))
    try:
        create = IncrementalCreate.model_validate({**body, "options": {}})
    except ValidationError as error:
        details = validation_details(list(error.errors()))
        raise ApiError(422, "invalid_request", validation_message(details), details) from None
    webhook = await run_in_threadpool(
        parse_webhook, str(create.webhook) if create.webhook else None, settings
    )
    job_id, existing = await run_in_threadpool(new_job_id, session, caller, create.id, settings)
    if existing is not None:
        return _accepted(existing, settings, 200)
    paths = flow.job_paths(settings, job_id)
    (paths.tour / "panos").mkdir(parents=True, exist_ok=True)
    job = transitions.new_job(job_id, caller.name, "incremental", options, webhook)
    await run_in_threadpool(_save, session, job)
    return _accepted(job, settings, 201)


def _save(session: Session, job: Job) -> None:
    session.add(job)
    session.commit()


@router.get(
    "",
    summary="List the caller's jobs",
    response_model=None,
    responses={200: {"model": JobPage}, **error_responses(403)},
)
def list_jobs(
    caller: CallerDep,
    settings: SettingsDep,
    session: SessionDep,
    state: Annotated[str | None, Query(description="Only jobs in this state.")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
    all: Annotated[bool, Query(description="Every owner's jobs (admin keys only).")] = False,
) -> dict:
    if state is not None and state not in JOB_STATES:
        raise ApiError(
            422,
            "invalid_request",
            f"state: must be one of {', '.join(JOB_STATES)}",
            [{"field": "state", "problem": "unknown state"}],
        )
    if all and not caller.admin:
        raise ApiError(403, "forbidden", "all=true needs an admin key")
    query = select(Job)
    if not all:
        query = query.where(Job.owner == caller.name)
    if state:
        query = query.where(Job.state == state)
    if cursor:
        created, job_id = _decode_cursor(cursor)
        query = query.where(
            (Job.created_at < created) | ((Job.created_at == created) & (Job.id < job_id))
        )
    rows = (
        session.execute(query.order_by(Job.created_at.desc(), Job.id.desc()).limit(limit + 1))
        .scalars()
        .all()
    )
    page = rows[:limit]
    next_cursor = None
    if len(rows) > limit:
        last = page[-1]
        next_cursor = _encode_cursor(last.created_at.isoformat(), last.id)
    return {"jobs": [job_view(j, settings) for j in page], "next_cursor": next_cursor}


def _encode_cursor(*parts: str) -> str:
    return base64.urlsafe_b64encode(json.dumps(parts).encode()).decode()


def _decode_cursor(cursor: str) -> tuple:
    import datetime as dt

    try:
        created, job_id = json.loads(base64.urlsafe_b64decode(cursor.encode()))
        if not isinstance(job_id, str):  # compared with a text column: anything else is a 500
            raise TypeError(job_id)
        return dt.datetime.fromisoformat(created), job_id
    except Exception:  # noqa: BLE001
        raise ApiError(422, "invalid_cursor", "cursor: pass next_cursor unchanged") from None


def _view_of(settings: Settings, caller: Caller, job_id: str) -> bytes:
    with read_session(settings.resolved_database_url) as session:
        job = get_job(session, job_id)
        if job is None or (job.owner != caller.name and not caller.admin):
            raise not_found()
        return json.dumps(job_view(job, settings)).encode()


@router.get(
    "/{job_id}",
    summary="A job's state, stage, progress, timings, errors and links",
    response_class=Response,
    responses={200: {"model": JobRecord}, **error_responses(404)},
)
async def get_job_route(job_id: str, request: Request) -> Response:
    # The hot path of polling clients: one thread hop for the database, JSON encoded once.
    settings: Settings = request.app.state.settings
    caller = current_caller(request)
    body = await run_in_threadpool(_view_of, settings, caller, job_id)
    return Response(body, media_type="application/json")


def _require_state(job: Job, allowed: tuple[str, ...], action: str) -> None:
    if job.state not in allowed:
        raise ApiError(
            409,
            "wrong_state",
            f"cannot {action} a job that is {job.state}; possible when {' or '.join(allowed)}",
            {"state": job.state},
        )


# Concurrent PUTs to one job, in one API process or several, must not both pass the count
# and size limits: each checks and writes under the job's upload lock file.
def _write_within_limits(
    settings: Settings, tour: Path, name: str, target: Path, data: bytes
) -> None:
    """Write ``data`` as ``target`` (replacing it) unless the job would then hold more than
    the upload limit or the disk would keep less than its free-space margin."""
    old = target.stat().st_size if target.is_file() else 0
    total = _tour_bytes(tour) - old + len(data)
    if total > settings.max_upload_bytes:
        raise ApiError(
            413,
            "upload_too_large",
            f"with {name} the job holds {total} bytes, over the limit of "
            f"{settings.max_upload_bytes} (PANOPLAN_MAX_UPLOAD_BYTES)",
        )
    uploads.check_free_space(settings, len(data))
    atomic_write_bytes(target, data)


def _store_pano(
    settings: Settings, job_id: str, tour: Path, name: str, target: Path, data: bytes, digest: str
) -> bool:
    """Check the job's limits and store one pano under the job's upload lock (held across
    API processes); whether it replaced one of the same name."""
    with file_lock(flow.job_paths(settings, job_id).root / "upload.lock"):
        present = [p.name for p in (tour / "panos").glob("*") if not p.name.startswith(".")]
        replacing = name in present
        stem = name.rsplit(".", 1)[0]
        clash = [p for p in present if p != name and p.rsplit(".", 1)[0] == stem]
        if clash:
            raise ApiError(
                409,
                "duplicate_pano",
                f"{name}: {clash[0]} has the same stem; delete it first or use another name",
            )
        if not replacing and len(present) + 1 > settings.max_panos:
            raise uploads.too_many_panos(settings, len(present) + 1)
        _write_within_limits(settings, tour, name, target, data)
        uploads.remember_sha256(target, digest)
    return replacing


def _store_layout(
    settings: Settings, job_id: str, tour: Path, filename: str, target: Path, data: bytes
) -> bool:
    """:func:`_store_pano` for a layout file."""
    with file_lock(flow.job_paths(settings, job_id).root / "upload.lock"):
        replacing = target.is_file()
        _write_within_limits(settings, tour, filename, target, data)
    return replacing


async def _read_body(request: Request, limit: int, code: str, what: str, setting: str) -> bytes:
    chunks = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise ApiError(
                413,
                code,
                f"{what} is over the limit of {limit} bytes ({setting})",
                {"limit": limit},
            )
        chunks.append(chunk)
    return b"".join(chunks)


def _check_sha(request: Request, data: bytes, name: str) -> str:
    digest = uploads.sha256_hex(data)
    claimed = request.headers.get("content-sha256")
    if claimed and claimed.strip().lower() != digest:
        raise ApiError(
            422,
            "checksum_mismatch",
            f"{name}: Content-SHA256 says {claimed.strip()} but the body hashes to {digest}; "
            "the upload was damaged, send it again",
            {"expected": claimed.strip(), "actual": digest},
        )
    return digest


def _tour_bytes(tour: Path) -> int:
    return sum(p.stat().st_size for p in tour.rglob("*") if p.is_file())


@router.put(
    "/{job_id}/panos/{filename}",
    summary="Upload (or replace) one pano",
    response_model=None,
    responses={
        200: {"model": UploadedPano, "description": "Replaced."},
        201: {"model": UploadedPano, "description": "Stored."},
        **error_responses(404, 409, 413, 415, 507),
    },
)
async def put_pano(
    filename: str,
    request: Request,
    job: JobDep,
    settings: SettingsDep,
) -> JSONResponse:
    _require_state(job, (JobState.UPLOADING,), "upload to")
    name = uploads.check_pano_name(filename)
    data = await _read_body(
        request, settings.max_image_bytes, "image_too_large", name, "PANOPLAN_MAX_IMAGE_BYTES"
    )
    digest = _check_sha(request, data, name)
    info = await run_in_threadpool(uploads.check_image, data, name, settings)
    tour = flow.job_paths(settings, job.id).tour
    target = tour / "panos" / name
    replacing = await run_in_threadpool(
        _store_pano, settings, job.id, tour, name, target, data, digest
    )
    body = {
        "name": name,
        "bytes": len(data),
        "sha256": digest,
        "width": info.width,
        "height": info.height,
        "replaced": replacing,
    }
    return JSONResponse(body, status_code=200 if replacing else 201)


@router.put(
    "/{job_id}/layouts/{filename}",
    summary="Upload (or replace) one layout file",
    response_model=None,
    responses={
        200: {"model": UploadedLayout, "description": "Replaced."},
        201: {"model": UploadedLayout, "description": "Stored."},
        **error_responses(404, 409, 413, 415, 507),
    },
)
async def put_layout(
    filename: str,
    request: Request,
    job: JobDep,
    settings: SettingsDep,
) -> JSONResponse:
    _require_state(job, (JobState.UPLOADING,), "upload to")
    uploads.layout_target(filename)
    data = await _read_body(
        request,
        settings.max_layout_bytes,
        "layout_too_large",
        filename,
        "PANOPLAN_MAX_LAYOUT_BYTES",
    )
    digest = _check_sha(request, data, filename)
    relative = uploads.check_layout(data, filename, settings)
    tour = flow.job_paths(settings, job.id).tour
    target = tour / relative
    replacing = await run_in_threadpool(
        _store_layout, settings, job.id, tour, filename, target, data
    )
    body = {"name": filename, "path": relative, "bytes": len(data), "sha256": digest}
    return JSONResponse(body, status_code=200 if replacing else 201)


@router.delete(
    "/{job_id}/panos/{filename}",
    status_code=204,
    summary="Remove one uploaded pano",
    responses=error_responses(404, 409),
)
def delete_pano(filename: str, job: JobDep, settings: SettingsDep) -> Response:
    _require_state(job, (JobState.UPLOADING,), "change the panos of")
    name = uploads.check_pano_name(filename)
    target = flow.job_paths(settings, job.id).tour / "panos" / name
    if not target.is_file():
        raise ApiError(404, "not_found", f"no pano {name!r} in this job")
    target.unlink()
    return Response(status_code=204)


@router.get(
    "/{job_id}/panos",
    summary="What has arrived",
    response_model=None,
    responses={200: {"model": PanoListing}, **error_responses(404)},
)
def list_panos(job: JobDep, settings: SettingsDep) -> dict:
    tour = flow.job_paths(settings, job.id).tour
    panos = []
    for path in sorted((tour / "panos").glob("*")):
        if path.name.startswith(".") or not path.is_file():
            continue
        info = path.stat()
        panos.append(
            {"name": path.name, "bytes": info.st_size, "sha256": uploads.file_sha256(path)}
        )
    layouts = []
    for path in [tour / uploads.ZIND_NAME, *sorted((tour / "horizon_net").glob("*.json"))]:
        if path.is_file():
            layouts.append(
                {
                    "name": path.name,
                    "path": str(path.relative_to(tour)),
                    "bytes": path.stat().st_size,
                }
            )
    return {
        "panos": panos,
        "layouts": layouts,
        "count": len(panos),
        "bytes": sum(p["bytes"] for p in panos) + sum(x["bytes"] for x in layouts),
        "limits": {"max_panos": settings.max_panos, "max_upload_bytes": settings.max_upload_bytes},
    }


@router.post(
    "/{job_id}/commit",
    status_code=202,
    summary="Finish an incremental upload",
    response_model=None,
    responses={202: {"model": JobRecord}, **error_responses(404, 409)},
)
def commit_job(
    job: JobDep,
    settings: SettingsDep,
    session: SessionDep,
) -> JSONResponse:
    _require_state(job, (JobState.UPLOADING,), "commit")
    tour = flow.job_paths(settings, job.id).tour
    _check_tour(tour, job.options or {})
    moved = transitions.commit(session, job.id)
    session.commit()
    if not moved.won:
        raise ApiError(409, "wrong_state", "the job was committed already")
    flow.dispatch(settings, job.id)
    session.refresh(job)
    return _accepted(job, settings, 202)


@router.post(
    "/{job_id}/cancel",
    summary="Stop the job (the running stage stops promptly)",
    response_model=None,
    responses={200: {"model": JobRecord}, **error_responses(404, 409)},
)
def cancel_job(
    job: JobDep,
    settings: SettingsDep,
    session: SessionDep,
) -> dict:
    _require_state(job, (JobState.UPLOADING, *ACTIVE_STATES), "cancel")
    moved = transitions.cancel(session, settings, job.id, job.state, job.generation, job.stage)
    session.commit()
    if not moved.won:
        raise ApiError(409, "wrong_state", "the job changed state meanwhile; look again")
    if moved.notify:
        flow.queue_webhook(settings, job.id)
    session.refresh(job)
    return job_view(job, settings)


def _apply_decisions(job: Job, out: Path, workspace: Workspace) -> None:
    """Hand the decisions recorded in the job's alignments.json to its pose graph."""
    from pipeline.data import TourError
    from pipeline.export import read_decisions
    from pipeline.run import apply_decisions

    if job.state != JobState.SUCCEEDED:
        raise ApiError(
            409,
            "wrong_state",
            f"the job is {job.state}: only a succeeded job's alignments can be re-solved",
        )
    if not (workspace.done("hypotheses") and workspace.done("verify")):
        raise ApiError(
            409,
            "decisions_unavailable",
            "the job's verified alignments are no longer on disk; restart it from scratch",
        )
    try:
        decisions = read_decisions(out / "alignments.json", workspace.load("hypotheses"))
    except TourError as error:
        # the message names the file; the caller knows it as alignments.json, not by its path
        message = str(error).replace(str(out / "alignments.json"), "alignments.json")
        raise ApiError(409, "decisions_unavailable", message) from error
    apply_decisions(workspace, decisions)


@router.post(
    "/{job_id}/restart",
    status_code=202,
    summary="Run an ended job again",
    response_model=None,
    responses={202: {"model": JobRecord}, **error_responses(404, 409, 410)},
)
def restart_job(
    job: JobDep,
    settings: SettingsDep,
    session: SessionDep,
    body: RestartBody | None = None,
) -> JSONResponse:
    _require_state(job, FINAL_STATES, "restart")
    if job.files_removed_at is not None:
        raise ApiError(
            409, "files_removed", "the job's files were removed after its retention time"
        )
    body = body or RestartBody()
    if body.apply_decisions and body.from_scratch:
        raise ApiError(
            422,
            "invalid_request",
            "apply_decisions re-solves the verified alignments and from_scratch drops them: "
            "give one of the two",
        )
    from pipeline.run import Workspace

    paths = flow.job_paths(settings, job.id)
    workspace = Workspace(paths.out)
    if body.apply_decisions:
        _apply_decisions(job, paths.out, workspace)
    from_scratch = body.from_scratch or (
        job.state == JobState.SUCCEEDED and not body.apply_decisions
    )
    if from_scratch:
        workspace.clear()
        for name in (*OUTPUT_FILES, WGS84_FILE):
            (paths.out / name).unlink(missing_ok=True)
    session.query(VerifyChunk).filter(VerifyChunk.job_id == job.id).delete()
    # Resume: keep the timings of the stages whose output is still on disk.
    kept = {s: t for s, t in (job.timings or {}).items() if workspace.done(s)}
    progress = {s: 1.0 for s in kept}
    moved = transitions.restart(
        session, job.id, job.state, job.generation, kept, progress, flow.overall_progress(progress)
    )
    if not moved.won:
        session.rollback()
        raise ApiError(409, "wrong_state", "the job changed state meanwhile; look again")
    session.commit()
    flow.dispatch(settings, job.id)
    session.refresh(job)
    return _accepted(job, settings, 202)


@router.delete(
    "/{job_id}",
    status_code=204,
    summary="Delete the job and its files",
    responses=error_responses(404, 409),
)
def delete_job(
    job: JobDep,
    settings: SettingsDep,
    session: SessionDep,
) -> Response:
    job_id = job.id
    session.query(VerifyChunk).filter(VerifyChunk.job_id == job_id).delete()
    session.delete(job)
    session.commit()
    # A task still running finds no record at its next watchdog look and stops.
    flow.remove_job_files(settings, job_id)
    return Response(status_code=204)
