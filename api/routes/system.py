"""Health, readiness, Prometheus metrics and the options schema."""

from __future__ import annotations

import datetime as dt
import logging
import shutil
import uuid
from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse, PlainTextResponse
from sqlalchemy import func, select, text

from api.deps import SessionDep, SettingsDep
from api.responses import Health
from core import flow
from core.db import JOB_STATES, Job, StageRun, WorkerBeat, utcnow

log = logging.getLogger("panoplan.api")

router = APIRouter(tags=["system"])


@router.get(
    "/healthz", summary="The process is up", response_model=None, responses={200: {"model": Health}}
)
def healthz() -> dict:
    return {"status": "ok"}


def _problem(part: str, error: BaseException) -> str:
    """What /readyz says of a failed check: the kind of error, never an address or a path
    (the log has those)."""
    log.warning("readyz: %s check failed: %s", part, error)
    return f"{type(error).__name__}; the server log has the details"


@router.get(
    "/readyz",
    summary="Broker reachable, a worker alive, data directory writable with room to spare",
    responses={503: {"description": "Not ready: the failing check says which part."}},
)
def readyz(settings: SettingsDep, session: SessionDep) -> JSONResponse:
    checks: dict[str, dict[str, Any]] = {}
    try:
        checks["broker"] = {"ok": True, "queue_depth": flow.queue_depth(settings)}
    except Exception as error:  # noqa: BLE001
        checks["broker"] = {"ok": False, "problem": _problem("broker", error)}
    try:
        session.execute(text("SELECT 1"))
        checks["database"] = {"ok": True}
        cutoff = utcnow() - dt.timedelta(seconds=settings.worker_timeout_s)
        alive = session.execute(
            select(func.count()).select_from(WorkerBeat).where(WorkerBeat.seen_at >= cutoff)
        ).scalar_one()
        checks["workers"] = {"ok": alive > 0, "alive": alive}
        if not alive:
            checks["workers"]["problem"] = (
                f"no worker heartbeat in the last {settings.worker_timeout_s:g} s; start one"
            )
    except Exception as error:  # noqa: BLE001
        checks["database"] = {"ok": False, "problem": _problem("database", error)}
    try:
        settings.jobs_dir.mkdir(parents=True, exist_ok=True)
        probe = settings.jobs_dir / f".probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"ok")
        probe.unlink()
        free = shutil.disk_usage(settings.data_dir).free
        checks["data_dir"] = {"ok": free >= settings.min_free_bytes, "free_bytes": free}
        if free < settings.min_free_bytes:
            checks["data_dir"]["problem"] = (
                f"{free} bytes free, under PANOPLAN_MIN_FREE_BYTES ({settings.min_free_bytes}): "
                "uploads are refused until space is freed"
            )
    except OSError as error:
        checks["data_dir"] = {"ok": False, "problem": _problem("data directory", error)}
    ready = all(c["ok"] for c in checks.values()) and "workers" in checks
    return JSONResponse(
        {"status": "ready" if ready else "not_ready", "checks": checks},
        status_code=200 if ready else 503,
    )


@router.get("/metrics", summary="Prometheus metrics", response_class=PlainTextResponse)
def metrics(settings: SettingsDep, session: SessionDep) -> PlainTextResponse:
    lines = [
        "# HELP panoplan_jobs Jobs by state.",
        "# TYPE panoplan_jobs gauge",
    ]
    counts = dict(session.execute(select(Job.state, func.count()).group_by(Job.state)).all())
    for state in JOB_STATES:
        lines.append(f'panoplan_jobs{{state="{state}"}} {counts.get(state, 0)}')
    lines += [
        "# HELP panoplan_stage_duration_seconds Time of finished stages.",
        "# TYPE panoplan_stage_duration_seconds summary",
    ]
    for stage, total, count in session.execute(
        select(StageRun.stage, func.sum(StageRun.seconds), func.count()).group_by(StageRun.stage)
    ).all():
        lines.append(f'panoplan_stage_duration_seconds_sum{{stage="{stage}"}} {float(total):.6f}')
        lines.append(f'panoplan_stage_duration_seconds_count{{stage="{stage}"}} {count}')
    lines += [
        "# HELP panoplan_queue_depth Messages waiting in the broker.",
        "# TYPE panoplan_queue_depth gauge",
    ]
    try:
        lines.append(f"panoplan_queue_depth {flow.queue_depth(settings)}")
    except Exception:  # noqa: BLE001 - the broker is down: say so, do not fail the scrape
        lines.append("panoplan_queue_depth NaN")
    cutoff = utcnow() - dt.timedelta(seconds=settings.worker_timeout_s)
    alive = session.execute(
        select(func.count()).select_from(WorkerBeat).where(WorkerBeat.seen_at >= cutoff)
    ).scalar_one()
    lines += [
        "# HELP panoplan_workers_alive Workers with a recent heartbeat.",
        "# TYPE panoplan_workers_alive gauge",
        f"panoplan_workers_alive {alive}",
    ]
    return PlainTextResponse("\n".join(lines) + "\n", media_type="text/plain; version=0.0.4")


def options_catalogue() -> dict[str, Any]:
    """Every job option with type, default, range and help, from the pipeline's pydantic model."""
    from pipeline.options import ReconstructOptions

    schema = ReconstructOptions.model_json_schema()
    options = []
    for name, field in ReconstructOptions.model_fields.items():
        prop = schema["properties"][name]
        variants = prop.get("anyOf", [prop])
        types = [v.get("type") for v in variants if v.get("type") and v.get("type") != "null"]
        allowed = next((v["enum"] for v in variants if "enum" in v), None)
        entry: dict[str, Any] = {
            "name": name,
            "flag": "--" + name.replace("_", "-"),
            "type": types[0] if len(types) == 1 else types,
            "nullable": any(v.get("type") == "null" for v in variants),
            "default": None
            if field.is_required()
            else field.get_default(call_default_factory=True),
            "help": field.description,
        }
        if allowed is not None:
            entry["enum"] = allowed
        for source, target in (
            ("minimum", "minimum"),
            ("maximum", "maximum"),
            ("exclusiveMinimum", "exclusive_minimum"),
            ("exclusiveMaximum", "exclusive_maximum"),
        ):
            for variant in variants:
                if source in variant:
                    entry[target] = variant[source]
        options.append(entry)
    return {"options": options, "schema": schema}


@router.get("/v1/options", summary="Every job option: type, default, allowed range, help")
def get_options() -> dict[str, Any]:
    return options_catalogue()
