"""One error shape everywhere: ``{"error": {"code", "message", "details"}}`` with a real status."""

from __future__ import annotations

import errno
import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("panoplan.api")


class ApiError(Exception):
    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        details: Any = None,
        headers: dict[str, str] | None = None,
    ):
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.details = details
        self.headers = headers


def error_body(code: str, message: str, details: Any = None) -> dict:
    return {"error": {"code": code, "message": message, "details": details}}


def not_found(what: str = "job") -> ApiError:
    return ApiError(404, "not_found", f"no such {what} (or it belongs to another API key)")


def _field(loc: tuple | list) -> str:
    return ".".join(str(part) for part in loc if part not in ("body", "query", "path"))


def validation_details(errors: list[dict], prefix: str = "") -> list[dict]:
    out = []
    for item in errors:
        field = _field(item.get("loc", ()))
        out.append(
            {"field": f"{prefix}{field}" if field else prefix.rstrip("."), "problem": item["msg"]}
        )
    return out


def validation_message(details: list[dict]) -> str:
    return "; ".join(f"{d['field']}: {d['problem']}" for d in details) or "invalid request"


STATUS_CODES = {
    400: "bad_request",
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    409: "conflict",
    413: "too_large",
    415: "unsupported_media_type",
    422: "invalid_request",
}


DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
STORAGE_FULL = (
    "insufficient_storage",
    "the server has no room for this upload now; try again later",
)


def insufficient_storage() -> ApiError:
    return ApiError(507, *STORAGE_FULL)


def install(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(_request: Request, error: ApiError) -> JSONResponse:
        return JSONResponse(
            error_body(error.code, error.message, error.details),
            status_code=error.status,
            headers=error.headers,
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, error: RequestValidationError) -> JSONResponse:
        details = validation_details(list(error.errors()))
        return JSONResponse(
            error_body("invalid_request", validation_message(details), details), status_code=422
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(_request: Request, error: StarletteHTTPException) -> JSONResponse:
        code = STATUS_CODES.get(error.status_code, "error")
        return JSONResponse(
            error_body(code, str(error.detail)),
            status_code=error.status_code,
            headers=getattr(error, "headers", None),
        )

    @app.exception_handler(OSError)
    async def _os_error(request: Request, error: OSError) -> JSONResponse:
        if error.errno in DISK_FULL:
            log.error(
                "%s %s: the data directory is full: %s", request.method, request.url.path, error
            )
            return JSONResponse(error_body(*STORAGE_FULL), status_code=507)
        return await _unexpected(request, error)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, error: Exception) -> JSONResponse:
        # the details (paths, addresses) are for the server's log, not for the caller
        log.exception("%s %s failed", request.method, request.url.path, exc_info=error)
        return JSONResponse(
            error_body("internal_error", f"internal error ({type(error).__name__}); the server "
                       "log has the details"),
            status_code=500,
        )  # fmt: skip
