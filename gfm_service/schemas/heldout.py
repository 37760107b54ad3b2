"""Held-out before/after pictures of an adapted version (``GET /v1/models/{version}/heldout``)."""

from __future__ import annotations

from pydantic import BaseModel, Field

from gfm_service.schemas.inference import EncodedMaps

__all__ = ["HeldoutFrame", "HeldoutPublic"]


class HeldoutFrame(BaseModel):
    """One held-out frame through the parent and the candidate (maps at ``width`` x ``height``)."""

    clip_id: int
    frame: int = Field(description="index of the frame in its clip (the centre of a held-out triplet)")
    image_png_b64: str = Field(description="the frame as the models saw it (resized to the maps' size), PNG")
    parent: EncodedMaps
    candidate: EncodedMaps


class HeldoutPublic(BaseModel):
    """``GET /v1/models/{version}/heldout``: the frames the gate held out of the job that made
    an adapted version (never trained on), predicted by its parent and by it."""

    version_id: int
    parent_id: int
    camera_id: str
    width: int
    height: int
    frames: list[HeldoutFrame]
