"""Service errors and the JSON error envelope.

Every 4xx/5xx the API returns has the body ``{"error": {"code": "...", "message": "..."}}``.
Services raise :class:`ServiceError` subclasses (they carry the HTTP status and a
machine-readable code); :func:`install_error_handlers` maps them and FastAPI's and
pydantic's validation errors onto the envelope. Anything unexpected is answered by
:class:`gfm_service.middleware.ServiceMiddleware` (a JSON 500 with a request id, the
details only in the log, the connection kept), not by a handler here: Starlette re-raises
after an ``Exception`` handler, which makes uvicorn drop the keep-alive connection.
"""

from __future__ import annotations

import json
import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from gfm_service.store.blobs import BlobCorrupt, BlobNotFound, BlobSwept

__all__ = [
    "ServiceError",
    "BadInput",
    "NotFound",
    "Conflict",
    "PayloadTooLarge",
    "QueueFull",
    "Unauthorized",
    "Forbidden",
    "InsufficientStorage",
    "ServiceUnavailable",
    "error_body",
    "error_json",
    "install_error_handlers",
]

log = logging.getLogger("gfm_service.errors")


class ServiceError(Exception):
    """An error with an HTTP status and a machine-readable code."""

    status: int = 400
    code: str = "bad_request"

    def __init__(self, message: str, code: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code


class BadInput(ServiceError):
    status, code = 422, "invalid_input"


class NotFound(ServiceError):
    status, code = 404, "not_found"


class Conflict(ServiceError):
    status, code = 409, "conflict"


class PayloadTooLarge(ServiceError):
    status, code = 413, "payload_too_large"


class QueueFull(ServiceError):
    status, code = 429, "queue_full"


class Unauthorized(ServiceError):
    status, code = 401, "unauthorized"


class Forbidden(ServiceError):
    status, code = 403, "forbidden"


class InsufficientStorage(ServiceError):
    status, code = 507, "insufficient_storage"


class ServiceUnavailable(ServiceError):
    """The request is fine but the server cannot serve it now (e.g. a weights blob is
    missing or failed its sha256 check)."""

    status, code = 503, "unavailable"


def error_body(code: str, message: str) -> dict[str, dict[str, str]]:
    return {"error": {"code": code, "message": message}}


def error_json(code: str, message: str) -> bytes:
    """:func:`error_body` as response bytes (for the ASGI middleware)."""
    return json.dumps(error_body(code, message)).encode()


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path"))
        parts.append(f"{loc or 'request'}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


_HTTP_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
               405: "method_not_allowed", 413: "body_too_large"}


def _pydantic_message(exc: ValidationError) -> str:
    parts = [f"{'.'.join(str(p) for p in err.get('loc', ())) or 'request'}: {err.get('msg', 'invalid')}"
             for err in exc.errors()]
    return "; ".join(parts) or "invalid request"


def install_error_handlers(app: FastAPI) -> None:
    """Register handlers so every error response uses the envelope."""

    @app.exception_handler(ServiceError)
    async def _service(_: Request, exc: ServiceError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse(error_body(exc.code, exc.message), status_code=exc.status, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(error_body("validation_error", _validation_message(exc)), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
        return JSONResponse(error_body(code, str(exc.detail)), status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(BlobSwept)
    async def _blob_swept(_: Request, exc: BlobSwept) -> JSONResponse:
        log.warning("write refused: its blob was swept before its rows committed", extra={"detail": str(exc)})
        return JSONResponse(error_body("blob_swept", "a blob this write stored was deleted by the garbage collector "
                                       "before the write committed (the write took longer than GFM_BLOB_GRACE_S); "
                                       "nothing was stored: retry"), status_code=503)

    @app.exception_handler(BlobNotFound)
    async def _blob_missing(_: Request, exc: BlobNotFound) -> JSONResponse:
        log.error("blob missing from the store", extra={"sha256": str(exc.args[0]) if exc.args else None})
        return JSONResponse(error_body("blob_missing", "a stored file this request needs is missing from the blob "
                                       "store; the data it belongs to is out of service"), status_code=503)

    @app.exception_handler(BlobCorrupt)
    async def _blob_corrupt(_: Request, exc: BlobCorrupt) -> JSONResponse:
        log.error("blob fails its sha256 check", extra={"sha256": exc.sha256, "actual": exc.actual})
        return JSONResponse(error_body("blob_corrupt", "a stored file this request needs fails its sha256 check; the "
                                       "data it belongs to is out of service"), status_code=503)

    @app.exception_handler(ValidationError)
    async def _model_validation(_: Request, exc: ValidationError) -> JSONResponse:
        # a request value that only a service-side model checks (e.g. a form field
        # rebuilt into a schema): still the client's input, so 422 naming the field
        return JSONResponse(error_body("validation_error", _pydantic_message(exc)), status_code=422)
