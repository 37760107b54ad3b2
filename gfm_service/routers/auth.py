"""``GET /v1/whoami``: the scope of the caller's token."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Header

from gfm_service.auth import caller_scope
from gfm_service.deps import SettingsDep, require_infer
from gfm_service.schemas.auth import WhoAmIPublic
from gfm_service.schemas.common import ERROR_RESPONSES

router = APIRouter(tags=["auth"], dependencies=[Depends(require_infer)], responses=ERROR_RESPONSES)


@router.get("/whoami", response_model=WhoAmIPublic)
async def whoami(settings: SettingsDep, authorization: Annotated[str | None, Header()] = None) -> WhoAmIPublic:
    return WhoAmIPublic(scope=caller_scope(settings, authorization), auth_enabled=settings.auth_enabled)
