"""``Annotated`` dependency aliases (override them in tests with ``app.dependency_overrides``).

All are ``async``: they only read attributes and headers, so they run on the event loop
instead of taking a thread of the pool that inference requests use.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request

from gfm_service.auth import Caller, Scope, authorize
from gfm_service.context import AppContext
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService
from gfm_service.services.heldout import HeldoutRenderer
from gfm_service.services.inference import InferenceEngine
from gfm_service.services.jobs import JobService
from gfm_service.services.registry import ModelRegistry
from gfm_service.services.storage import StorageService
from gfm_service.services.streams import StreamService
from gfm_service.settings import Settings

__all__ = [
    "ContextDep", "SettingsDep", "CamerasDep", "RegistryDep", "EngineDep", "ClipsDep", "JobsDep",
    "StreamsDep", "HeldoutDep", "StorageDep", "Requires", "require_infer", "require_ingest", "require_read",
    "require_frames", "require_admin", "CallerDep",
]


async def get_context(request: Request) -> AppContext:
    return request.app.state.ctx


ContextDep = Annotated[AppContext, Depends(get_context)]


async def _settings(ctx: ContextDep) -> Settings:
    return ctx.settings


async def _cameras(ctx: ContextDep) -> CameraService:
    return ctx.cameras


async def _registry(ctx: ContextDep) -> ModelRegistry:
    return ctx.registry


async def _engine(ctx: ContextDep) -> InferenceEngine:
    return ctx.engine


async def _clips(ctx: ContextDep) -> ClipService:
    return ctx.clips


async def _jobs(ctx: ContextDep) -> JobService:
    return ctx.jobs


async def _streams(ctx: ContextDep) -> StreamService:
    return ctx.streams


async def _heldout(ctx: ContextDep) -> HeldoutRenderer:
    return ctx.heldout


async def _storage(ctx: ContextDep) -> StorageService:
    return ctx.storage


SettingsDep = Annotated[Settings, Depends(_settings)]
CamerasDep = Annotated[CameraService, Depends(_cameras)]
RegistryDep = Annotated[ModelRegistry, Depends(_registry)]
EngineDep = Annotated[InferenceEngine, Depends(_engine)]
ClipsDep = Annotated[ClipService, Depends(_clips)]
JobsDep = Annotated[JobService, Depends(_jobs)]
StreamsDep = Annotated[StreamService, Depends(_streams)]
HeldoutDep = Annotated[HeldoutRenderer, Depends(_heldout)]
StorageDep = Annotated[StorageService, Depends(_storage)]


def _caller_of(request: Request) -> Caller:
    """The caller :class:`~gfm_service.middleware.ServiceMiddleware` identified for this request
    (it does for every route with a :class:`Requires`, before the body is read)."""
    caller = getattr(request.state, "caller", None)
    if caller is None:
        raise RuntimeError("no caller in the request state: the app must run behind ServiceMiddleware")
    return caller


class Requires:
    """A route (or router) dependency: the caller holds one of ``scopes`` and, on a path with a
    ``{camera_id}``, may act on that camera. The middleware finds these in each route's
    dependencies and applies the same check before the body is read; here it is checked again
    on the caller the middleware identified."""

    def __init__(self, *scopes: Scope) -> None:
        self.scopes = frozenset(scopes)

    async def __call__(self, request: Request,
                       authorization: Annotated[str | None, Header()] = None) -> None:  # the OpenAPI's bearer header
        authorize(_caller_of(request), self.scopes, request.path_params.get("camera_id"))


require_infer = Requires(Scope.infer)
"""Inference, cameras, pointers, accepted versions (every token)."""
require_ingest = Requires(Scope.ingest)
"""Posting stream frames (camera tokens for their cameras, admin)."""
require_frames = Requires(Scope.read, Scope.ingest)
"""Reading raw stream frames (read tokens, camera tokens for their cameras, admin)."""
require_read = Requires(Scope.read)
"""Jobs, clips, every version's record, weights and held-out renders (read tokens, admin)."""
require_admin = Requires(Scope.admin)
"""Writes."""


async def caller(request: Request) -> Caller:
    """The caller, for the checks a route makes on a resource (its camera, a version's status)."""
    return _caller_of(request)


CallerDep = Annotated[Caller, Depends(caller)]
