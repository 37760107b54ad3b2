"""Optional bearer-token auth: scopes a token holds, and the cameras it is bound to.

Four kinds of token (settings; docs/SECURITY.md has the route-by-route table):

- ``infer_tokens``: scope ``infer``: inference, cameras, production pointers, and the accepted
  versions (records and weights);
- ``camera_tokens`` (token -> cameras): what a vehicle holds: ``infer`` and ``ingest`` (post stream
  frames and read them back), for its cameras only;
- ``read_tokens``: ``infer`` and ``read``: every read, raw frames, jobs, rejected and candidate
  versions and their held-out renders included;
- ``admin_tokens``: every scope, writes included.

With no tokens configured every request is allowed, as admin. The decision is made from the
``Authorization`` header and the path alone, by :class:`gfm_service.middleware.ServiceMiddleware`
before any body byte is read: it identifies the caller once (:class:`TokenTable`) and leaves it in
the request's state, where the routes' dependencies (:class:`gfm_service.deps.Requires`, which also
document the scopes in the OpenAPI) check it again. Checks that need a resource (the camera a form
names, the camera and status of a version) are made by the route on the :class:`Caller`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from enum import Enum

from gfm_service.errors import Forbidden, Unauthorized
from gfm_service.settings import Settings

__all__ = ["ANYONE", "Caller", "Scope", "TokenTable", "authorize"]


class Scope(str, Enum):
    infer = "infer"
    ingest = "ingest"
    read = "read"
    admin = "admin"


_INFER = frozenset({Scope.infer})
_VEHICLE = frozenset({Scope.infer, Scope.ingest})
_READ = frozenset({Scope.infer, Scope.read})
_ADMIN = frozenset(Scope)


@dataclass(frozen=True)
class Caller:
    """Who a request comes from: its token's scopes, and the cameras it is bound to (None: all)."""

    scopes: frozenset[Scope]
    cameras: frozenset[str] | None = None

    @property
    def scope(self) -> Scope:
        """The strongest scope held (what ``GET /v1/whoami`` reports)."""
        for s in (Scope.admin, Scope.read, Scope.ingest):
            if s in self.scopes:
                return s
        return Scope.infer

    def has(self, scope: Scope) -> bool:
        return scope in self.scopes

    def may_use(self, camera_id: str | None) -> bool:
        """Whether the token may act on ``camera_id`` (None: no camera named, e.g. inline intrinsics)."""
        return self.cameras is None or camera_id in self.cameras

    def require_camera(self, camera_id: str | None) -> None:
        """403 ``camera_not_allowed`` unless :meth:`may_use` ``camera_id``."""
        if not self.may_use(camera_id):
            named = "no camera" if camera_id is None else f"camera {camera_id!r}"
            raise Forbidden(f"this token is bound to cameras {sorted(self.cameras or ())} and may not act on {named}",
                            code="camera_not_allowed")

    def sees_version(self, status: str, camera_id: str | None) -> bool:
        """Whether the token may read a version's record and weights: every version with ``read``;
        otherwise accepted ones, of no camera or of a camera it may act on."""
        return self.has(Scope.read) or (status == "accepted" and (camera_id is None or self.may_use(camera_id)))

    def require_version(self, version_id: int, status: str, camera_id: str | None) -> None:
        """403 unless :meth:`sees_version` (``insufficient_scope``, or ``camera_not_allowed``)."""
        if self.sees_version(status, camera_id):
            return
        if status != "accepted":
            raise Forbidden(f"model version {version_id} is {status}: its record and weights need the 'read' scope",
                            code="insufficient_scope")
        self.require_camera(camera_id)


ANYONE = Caller(_ADMIN)
"""The caller of every request while auth is off."""


def _digest(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


class TokenTable:
    """Every configured token, keyed by the sha256 of its value: one dict lookup per request
    whatever the fleet's size, where comparing the presented token with each configured one in
    constant time costs one compare per token (0.6 ms for 10,000 camera tokens). The lookup's
    timing depends only on the digest of the presented guess, which tells nothing about a valid
    token."""

    def __init__(self, settings: Settings) -> None:
        self.enabled = settings.auth_enabled
        kinds = ((settings.infer_tokens, Caller(_INFER)), (settings.read_tokens, Caller(_READ)),
                 (settings.admin_tokens, ANYONE))
        self._callers = {_digest(t): caller for tokens, caller in kinds for t in tokens}
        self._callers.update({_digest(t): Caller(_VEHICLE, frozenset(cameras))
                              for t, cameras in settings.camera_tokens.items()})

    def identify(self, authorization: str | None) -> Caller:
        """The caller the ``Authorization`` header names (401 when it is missing or unknown)."""
        if not self.enabled:
            return ANYONE
        if not authorization or not authorization.lower().startswith("bearer "):
            raise Unauthorized("missing bearer token (Authorization: Bearer <token>)", code="missing_token")
        caller = self._callers.get(_digest(authorization[7:].strip()))
        if caller is None:
            raise Unauthorized("unknown bearer token", code="invalid_token")
        return caller


def authorize(caller: Caller, any_of: frozenset[Scope], camera_id: str | None = None) -> None:
    """403 ``insufficient_scope`` unless ``caller`` holds one of the scopes ``any_of``, and for a
    route whose path names a ``camera_id``, 403 ``camera_not_allowed`` unless it may act on it."""
    if not caller.scopes & any_of:
        wanted = " or ".join(sorted(repr(s.value) for s in any_of))
        raise Forbidden(f"this token lacks the {wanted} scope", code="insufficient_scope")
    if camera_id is not None:
        caller.require_camera(camera_id)
