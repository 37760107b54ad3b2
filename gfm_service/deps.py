"""``Annotated`` dependency aliases (override them in tests with ``app.dependency_overrides``).

All are ``async``: they only read attributes and headers, so they run on the event loop
instead of taking a thread of the pool that inference requests use.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request

from gfm_service.auth import Scope, authorize, has_scope
from gfm_service.context import AppContext
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService
from gfm_service.services.heldout import HeldoutRenderer
from gfm_service.services.inference import InferenceEngine
from gfm_service.services.jobs import JobService
from gfm_service.services.registry import ModelRegistry
from gfm_service.services.streams import StreamService
from gfm_service.settings import Settings

__all__ = [
    "ContextDep", "SettingsDep", "CamerasDep", "RegistryDep", "EngineDep", "ClipsDep", "JobsDep",
    "StreamsDep", "HeldoutDep", "require_infer", "require_admin", "CallerIsAdminDep",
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


SettingsDep = Annotated[Settings, Depends(_settings)]
CamerasDep = Annotated[CameraService, Depends(_cameras)]
RegistryDep = Annotated[ModelRegistry, Depends(_registry)]
EngineDep = Annotated[InferenceEngine, Depends(_engine)]
ClipsDep = Annotated[ClipService, Depends(_clips)]
JobsDep = Annotated[JobService, Depends(_jobs)]
StreamsDep = Annotated[StreamService, Depends(_streams)]
HeldoutDep = Annotated[HeldoutRenderer, Depends(_heldout)]


async def require_infer(settings: SettingsDep, authorization: Annotated[str | None, Header()] = None) -> None:
    """Router dependency: the ``infer`` scope (inference and every read)."""
    authorize(settings, authorization, Scope.infer)


async def require_admin(settings: SettingsDep, authorization: Annotated[str | None, Header()] = None) -> None:
    """Route dependency: the ``admin`` scope (writes)."""
    authorize(settings, authorization, Scope.admin)


async def caller_is_admin(settings: SettingsDep, authorization: Annotated[str | None, Header()] = None) -> bool:
    """True for an admin token, or for every caller when auth is off (then everyone may write)."""
    return has_scope(settings, authorization, Scope.admin)


CallerIsAdminDep = Annotated[bool, Depends(caller_is_admin)]
