"""Optional bearer-token auth with two scopes: ``infer`` (inference + reads) and ``admin``.

Admin tokens imply the infer scope. With no tokens configured every request is allowed.
The decision is made from the ``Authorization`` header alone, by
:class:`gfm_service.middleware.ServiceMiddleware` before any body byte is read (and again
by the routes' dependencies, which also document the scopes in the OpenAPI).
"""

from __future__ import annotations

import hmac
from enum import Enum

from gfm_service.errors import Forbidden, Unauthorized
from gfm_service.settings import Settings

__all__ = ["Scope", "authorize", "caller_scope", "has_scope"]


class Scope(str, Enum):
    infer = "infer"
    admin = "admin"


def _matches(token: str, candidates: list[str]) -> bool:
    return any(hmac.compare_digest(token.encode(), c.encode()) for c in candidates)


def authorize(settings: Settings, authorization: str | None, scope: Scope) -> None:
    """Raise 401 for a missing/unknown token, 403 for a known token without ``scope``."""
    if not settings.auth_enabled:
        return
    if not authorization or not authorization.lower().startswith("bearer "):
        raise Unauthorized("missing bearer token (Authorization: Bearer <token>)", code="missing_token")
    token = authorization[7:].strip()
    if _matches(token, settings.admin_tokens):
        return
    if _matches(token, settings.infer_tokens):
        if scope is Scope.infer:
            return
        raise Forbidden(f"this token lacks the {scope.value!r} scope", code="insufficient_scope")
    raise Unauthorized("unknown bearer token", code="invalid_token")


def has_scope(settings: Settings, authorization: str | None, scope: Scope) -> bool:
    """Whether :func:`authorize` would let this header through for ``scope``."""
    try:
        authorize(settings, authorization, scope)
    except (Unauthorized, Forbidden):
        return False
    return True


def caller_scope(settings: Settings, authorization: str | None) -> Scope:
    """The strongest scope this header holds (401 for a missing or unknown token); with
    auth off every caller is admin, as :func:`authorize` lets every request through."""
    authorize(settings, authorization, Scope.infer)
    return Scope.admin if has_scope(settings, authorization, Scope.admin) else Scope.infer
