"""What the caller's token may do (``GET /v1/whoami``)."""

from __future__ import annotations

from pydantic import BaseModel, Field

from gfm_service.auth import Scope

__all__ = ["WhoAmIPublic"]


class WhoAmIPublic(BaseModel):
    """The strongest scope the request's token holds. Clients (the console) use it to show
    or hide write actions; the server enforces the scopes on every route regardless."""

    scope: Scope = Field(description="admin tokens imply infer")
    auth_enabled: bool = Field(description="false: no tokens configured, every caller is admin")
