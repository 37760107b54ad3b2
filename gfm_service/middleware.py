"""The service's one ASGI middleware: decide before the body, bound the body, never leak a 500.

Pure ASGI (no ``BaseHTTPMiddleware``), so it sees the request before any body byte is read
and wraps ``receive`` itself. For every HTTP request it

1. gives the request an id (``X-Request-ID`` on every response);
2. finds the route the router will pick (same ``Route.matches``), and from the route's
   dependencies the scopes it needs (:class:`~gfm_service.deps.Requires`): a missing, unknown
   or too weak token, or a camera-bound token on another camera's path, is answered 401/403
   **from the headers and the path alone**;
3. applies the route's body limit (:class:`BodyPolicy`): a ``Content-Length`` above it is
   answered 413 at once, and a body without one (chunked) is counted while it streams and
   cut off with 413 as soon as the running total passes the limit;
4. turns any exception that escapes the app into a JSON 500 (or 507 when the disk is
   full) carrying the request id, with the details only in the log, so the keep-alive
   connection stays usable;
5. records the access log line and the request metrics.
"""

from __future__ import annotations

import errno
import logging
import sqlite3
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import re

from fastapi.routing import APIRoute
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gfm_service.auth import Scope as AuthScope
from gfm_service.auth import TokenTable, authorize
from gfm_service.deps import Requires
from gfm_service.errors import ServiceError, error_json
from gfm_service.settings import Settings

__all__ = ["BodyPolicy", "BodyTooLarge", "RouteRule", "ServiceMiddleware", "FORM_OVERHEAD", "route_rules", "storage_full"]

log = logging.getLogger("gfm_service.errors")
access = logging.getLogger("gfm_service.access")

FORM_OVERHEAD = 256 * 1024
"""Bytes a multipart upload may carry beyond its file limit (boundaries, form fields)."""


class BodyTooLarge(StarletteHTTPException):
    """Raised from ``receive`` once a body passes its route's limit (FastAPI re-raises
    HTTP exceptions from body parsing, so this reaches the handler or the middleware)."""

    def __init__(self, limit: int, what: str) -> None:
        super().__init__(413, f"request body exceeds the limit of {limit} bytes for {what}")
        self.limit = limit


@dataclass(frozen=True)
class BodyPolicy:
    """What a route needs before its body is read: token scopes (each a set of which one must be
    held; empty: open) and a byte limit."""

    template: str
    scopes: tuple[frozenset[AuthScope], ...]
    limit: int


_PG_DISK_FULL = "53100"  # PostgreSQL's SQLSTATE disk_full ("could not extend file")
_S3_FULL_CODES = frozenset({"XMinioStorageFull", "StorageFull"})


def storage_full(exc: BaseException) -> bool:
    """True when ``exc`` (or its cause/context chain) says the storage is full: the disk or a
    quota (``ENOSPC``/``EDQUOT``), SQLite's ``SQLITE_FULL``, PostgreSQL's ``disk_full``, or an
    S3-compatible store's HTTP 507 (MinIO ``XMinioStorageFull``)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if isinstance(e, sqlite3.Error) and (getattr(e, "sqlite_errorcode", None) == 13 or "disk is full" in str(e)):
            return True
        if getattr(e, "sqlstate", None) == _PG_DISK_FULL:  # psycopg errors carry their SQLSTATE
            return True
        response = getattr(e, "response", None)  # botocore's ClientError
        if isinstance(response, dict) and (response.get("Error", {}).get("Code") in _S3_FULL_CODES
                                           or response.get("ResponseMetadata", {}).get("HTTPStatusCode") == 507):
            return True
        e = e.__cause__ or e.__context__
    return False


@dataclass(frozen=True)
class RouteRule:
    """One route as the middleware matches it: methods, the full path template and its regex."""

    methods: frozenset[str]
    template: str
    regex: re.Pattern[str]
    scopes: tuple[frozenset[AuthScope], ...]


def route_rules(prefix: str, routes: list[Any]) -> list[RouteRule]:
    """Rules for the ``APIRoute`` s of a router (paths as the router holds them, ``prefix``
    prepended), with the scope each route's dependencies require."""
    rules = []
    for route in routes:
        if isinstance(route, APIRoute):
            template = prefix + route.path
            regex, _, _ = compile_path(template)
            rules.append(RouteRule(frozenset(route.methods or ()), template, regex, _route_scopes(route)))
    return rules


def _route_scopes(route: APIRoute) -> tuple[frozenset[AuthScope], ...]:
    """Every :class:`Requires` among the route's dependencies (the router's and its own: FastAPI
    runs them all, so a caller must pass each)."""
    found: set[frozenset[AuthScope]] = set()
    stack = [route.dependant]
    while stack:
        dep = stack.pop()
        if isinstance(dep.call, Requires):
            found.add(dep.call.scopes)
        stack.extend(dep.dependencies)
    return tuple(sorted(found, key=sorted))


class ServiceMiddleware:
    """See the module docstring. ``rules`` are the routes in the router's order (the first
    full match wins, as in the router); ``body_limits`` maps ``(METHOD, template)`` to a
    callable of the settings giving that route's limit; every other route gets
    ``settings.max_json_bytes``."""

    def __init__(self, app: ASGIApp, *, rules: Callable[[], list[RouteRule]], settings: Settings,
                 body_limits: dict[tuple[str, str], Callable[[Settings], int]],
                 metrics: Callable[[], Any] | None = None, infer_route: str | None = None) -> None:
        self.app = app
        self.rules = rules
        self.settings = settings
        self.tokens = TokenTable(settings)
        self.body_limits = body_limits
        self.metrics = metrics
        self.infer_route = infer_route
        self._table: list[tuple[RouteRule, dict[str, BodyPolicy]]] | None = None

    def _policies(self) -> list[tuple[RouteRule, dict[str, BodyPolicy]]]:
        if self._table is None:
            table = []
            for rule in self.rules():
                per_method = {}
                for m in rule.methods:
                    limit = self.body_limits.get((m, rule.template), lambda s: s.max_json_bytes)(self.settings)
                    per_method[m] = BodyPolicy(rule.template, rule.scopes, limit)
                table.append((rule, per_method))
            self._table = table
        return self._table

    def policy(self, scope: Scope) -> tuple[BodyPolicy, dict[str, str]]:
        """The policy of the route ``scope`` will be routed to (unmatched: open, JSON limit) and
        the path's parameters."""
        path, method = scope.get("path", ""), scope.get("method", "")
        for rule, per_method in self._policies():
            if method in per_method and (match := rule.regex.match(path)):
                return per_method[method], match.groupdict()
        return BodyPolicy("unmatched", (), self.settings.max_json_bytes), {}

    # --- the request ------------------------------------------------------------------
    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        request_id = uuid.uuid4().hex[:16]
        scope.setdefault("state", {})["request_id"] = request_id
        policy, params = self.policy(scope)
        state = {"status": 500, "started": False}

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                state["started"], state["status"] = True, message["status"]
                message = {**message, "headers": [*message.get("headers", []), (b"x-request-id", request_id.encode())]}
            await send(message)

        try:
            await self._handle(scope, receive, send_with_id, policy, params, request_id, state)
        finally:
            self._record(scope, policy, int(state["status"]), start)

    async def _handle(self, scope: Scope, receive: Receive, send: Send, policy: BodyPolicy, params: dict[str, str],
                      request_id: str, state: dict[str, Any]) -> None:
        headers = Headers(scope=scope)
        if policy.scopes:
            try:
                caller = self.tokens.identify(headers.get("authorization"))  # once: the routes read it from the state
                for any_of in policy.scopes:
                    authorize(caller, any_of, params.get("camera_id"))
            except ServiceError as e:
                extra = [(b"www-authenticate", b"Bearer")] if e.status == 401 else []
                await _send_json(send, e.status, e.code, e.message, extra)
                return
            scope["state"]["caller"] = caller
        what = f"{scope.get('method', '')} {policy.template}"
        length = headers.get("content-length")
        if length is not None:
            if not length.strip().isdigit():
                await _send_json(send, 400, "invalid_content_length", f"Content-Length {length!r} is not a byte count")
                return
            if int(length) > policy.limit:
                await _send_json(send, 413, "body_too_large", f"request body of {int(length)} bytes exceeds the limit "
                                 f"of {policy.limit} bytes for {what}")
                return
        total = 0

        async def receive_limited() -> Message:
            nonlocal total
            message = await receive()
            if message["type"] == "http.request":
                total += len(message.get("body", b""))
                if total > policy.limit:
                    raise BodyTooLarge(policy.limit, what)
            return message

        try:
            await self.app(scope, receive_limited, send)
        except BodyTooLarge as e:
            if not state["started"]:
                await _send_json(send, 413, "body_too_large", str(e.detail))
        except Exception as exc:  # noqa: BLE001 - the last line of defence: log, answer, keep the connection
            full = storage_full(exc)
            log.error("unhandled error" if not full else "storage full",
                      exc_info=exc, extra={"request_id": request_id, "route": policy.template})
            if state["started"]:
                return  # the response is under way; uvicorn closes this connection
            if full:
                await _send_json(send, 507, "insufficient_storage",
                                 f"the server's storage is full; nothing was stored (request id {request_id})")
            else:
                await _send_json(send, 500, "internal_error",
                                 f"internal error (request id {request_id}); the details are in the server log")

    def _record(self, scope: Scope, policy: BodyPolicy, status: int, start: float) -> None:
        elapsed = time.perf_counter() - start
        method = scope.get("method", "")
        access.info("request", extra={"method": method, "route": policy.template, "status": status,
                                       "ms": round(elapsed * 1000.0, 2),
                                       "request_id": scope.get("state", {}).get("request_id")})
        metrics = self.metrics() if self.metrics is not None else None
        if metrics is not None:
            metrics.requests.labels(method, policy.template, str(status)).inc()
            metrics.latency.labels(method, policy.template).observe(elapsed)
            if policy.template == self.infer_route and status == 200:
                metrics.inference.observe(elapsed)


async def _send_json(send: Send, status: int, code: str, message: str,
                     extra_headers: list[tuple[bytes, bytes]] | None = None) -> None:
    body = error_json(code, message)
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *(extra_headers or [])]})
    await send({"type": "http.response.body", "body": body})
