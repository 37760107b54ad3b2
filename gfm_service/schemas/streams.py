"""Stream frame schemas."""

from __future__ import annotations

from pydantic import BaseModel

from gfm_service.schemas.common import ListPublic
from gfm_service.schemas.inference import InferencePublic

__all__ = ["FramePublic", "FrameListPublic", "FrameAppendPublic"]


class FramePublic(BaseModel):
    id: int
    camera_id: str
    timestamp: float | None
    has_pose: bool
    sha256: str
    created: float


class FrameListPublic(ListPublic[FramePublic]):
    """Response of ``GET /v1/cameras/{camera_id}/frames``: the buffer, oldest first, and
    how many frames it holds at most (``count / capacity`` is its fill)."""

    capacity: int


class FrameAppendPublic(BaseModel):
    """Response of ``POST /v1/cameras/{camera_id}/frames``."""

    frame: FramePublic
    buffered: int
    job_id: int | None = None
    inference: InferencePublic | None = None
