"""Model registry schemas: versions, production pointers and their history."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field, model_validator

from gfm_service.schemas.common import MAX_ID, Strict

__all__ = [
    "VersionStatus",
    "VersionSource",
    "ModelVersionPublic",
    "ProductionUpdate",
    "ProductionEvent",
    "ProductionPublic",
]

VersionStatus = Literal["candidate", "rejected", "accepted"]
VersionSource = Literal["base", "import", "adaptation"]


class ModelVersionPublic(BaseModel):
    """An immutable registered checkpoint (weights are at ``/v1/models/{id}/weights``)."""

    id: int
    parent_id: int | None
    camera_id: str | None
    clip_ids: list[int]
    source: VersionSource
    status: VersionStatus
    config: dict[str, Any]
    provenance: dict[str, Any]
    gate: dict[str, Any] | None
    sha256: str
    size: int
    job_id: int | None
    created: float


class ProductionUpdate(Strict):
    """Body of ``PUT /v1/cameras/{camera_id}/production``: a version, or ``rollback``."""

    version: int | None = Field(None, ge=1, le=MAX_ID)
    rollback: bool = False

    @model_validator(mode="after")
    def _exactly_one(self) -> "ProductionUpdate":
        if (self.version is None) == (not self.rollback):
            raise ValueError("give either version (promote) or rollback=true")
        return self


class ProductionEvent(BaseModel):
    version_id: int
    previous_version_id: int | None
    action: Literal["promote", "rollback"]
    created: float


class ProductionPublic(BaseModel):
    camera_id: str
    version: int
    is_default: bool = Field(description="true when the camera has no pointer yet and uses the base")
    history: list[ProductionEvent]
