"""Injected dependencies: settings, database session, the calling key."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from api.auth import ANONYMOUS, Caller, KeyStore
from api.errors import ApiError, not_found
from core.config import Settings
from core.db import Job, get_job, session_scope


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    with session_scope(request.app.state.settings.resolved_database_url) as session:
        yield session


def current_caller(request: Request) -> Caller:
    keys: KeyStore = request.app.state.keys
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() == "bearer" and token.strip():
        caller = keys.lookup(token.strip())
        if caller is not None:
            return caller
        raise ApiError(
            401,
            "unauthorized",
            "unknown API key; check the key in `Authorization: Bearer <key>`",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if keys.anonymous:
        return Caller(name=ANONYMOUS, admin=True)
    raise ApiError(
        401,
        "unauthorized",
        "missing API key; send `Authorization: Bearer <key>`",
        headers={"WWW-Authenticate": "Bearer"},
    )


def owned_job(
    job_id: str,
    session: Annotated[Session, Depends(get_session)],
    caller: Annotated[Caller, Depends(current_caller)],
) -> Job:
    """The caller's job; another key's job is a 404, so ids leak nothing."""
    job = get_job(session, job_id)
    if job is None or (job.owner != caller.name and not caller.admin):
        raise not_found()
    return job


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
CallerDep = Annotated[Caller, Depends(current_caller)]
JobDep = Annotated[Job, Depends(owned_job)]
