"""``GET /v1/whoami``: the scope of the caller's token."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from gfm_service.auth import Scope
from gfm_service.deps import CallerDep, SettingsDep, require_infer
from gfm_service.schemas.auth import WhoAmIPublic
from gfm_service.schemas.common import ERROR_RESPONSES

router = APIRouter(tags=["auth"], dependencies=[Depends(require_infer)], responses=ERROR_RESPONSES)


@router.get("/whoami", response_model=WhoAmIPublic)
async def whoami(settings: SettingsDep, caller: CallerDep) -> WhoAmIPublic:
    return WhoAmIPublic(scope=caller.scope, scopes=sorted(caller.scopes, key=list(Scope).index),
                        cameras=None if caller.cameras is None else sorted(caller.cameras),
                        auth_enabled=settings.auth_enabled)
