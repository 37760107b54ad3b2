"""What the caller's token may do (``GET /v1/whoami``)."""

from __future__ import annotations

from pydantic import BaseModel, Field

from gfm_service.auth import Scope

__all__ = ["WhoAmIPublic"]


class WhoAmIPublic(BaseModel):
    """The strongest scope the request's token holds. Clients (the console) use it to show
    or hide write actions; the server enforces the scopes on every route regardless."""

    scope: Scope = Field(description="the strongest scope held (admin > read > ingest > infer)")
    scopes: list[Scope] = Field(description="every scope held: infer tokens infer; camera tokens infer and ingest; "
                                            "read tokens infer and read; admin tokens all")
    cameras: list[str] | None = Field(description="the cameras a camera token is bound to; None: every camera")
    auth_enabled: bool = Field(description="false: no tokens configured, every caller is admin")
