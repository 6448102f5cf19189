"""The FastAPI application factory."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from pathlib import Path

from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.staticfiles import StaticFiles

from api import errors
from api.auth import KeyStore
from api.retention import remove_expired
from api.routes import jobs, results, system
from core.config import Settings, get_settings
from core.db import get_engine

log = logging.getLogger("panoplan.api")
WORKBENCH_DIR = Path(__file__).parent / "workbench"


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    keys = KeyStore(settings)  # refuses to start without keys unless anonymous is allowed
    settings.jobs_dir.mkdir(parents=True, exist_ok=True)
    get_engine(settings.resolved_database_url)  # creates the tables
    import pipeline.run  # noqa: F401 - so the first request does not pay for it

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        async def cleanup() -> None:
            while True:
                try:
                    removed = await run_in_threadpool(remove_expired, settings)
                    if removed:
                        log.info("removed the files of %d expired jobs", len(removed))
                except Exception as error:  # noqa: BLE001 - retry next round
                    log.warning("retention cleanup: %s", error)
                await asyncio.sleep(settings.cleanup_interval_s)

        task = asyncio.create_task(cleanup())
        try:
            yield
        finally:
            task.cancel()

    app = FastAPI(
        title="panoplan",
        version="0.1.0",
        description="Sparse 360° panoramas of a home in, 2D floorplan out (SALVe).",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.keys = keys
    errors.install(app)
    app.include_router(system.router)
    app.include_router(jobs.router)
    app.include_router(results.router)
    # the annotators' workbench: static files, nothing to build
    app.mount("/ui", StaticFiles(directory=WORKBENCH_DIR, html=True), name="ui")
    return app


def app_from_env() -> FastAPI:
    """For ``uvicorn --factory api.main:app_from_env``."""
    return create_app()
