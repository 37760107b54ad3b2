"""Inference request options and response schemas.

The request is multipart form data (the image file plus form fields, see the router); the
JSON response carries each requested map as base64 ``.npy`` (lossless float32 / bool), read
with ``np.load(io.BytesIO(base64.b64decode(map.npy_b64)))``. With ``format=npz`` the body
is instead one ``.npz`` archive (``application/octet-stream``) and this same metadata, minus
``maps``, is in the ``X-GfM-Meta`` response header as JSON.
"""

from __future__ import annotations

from enum import Enum

from pydantic import BaseModel, Field

from gfm_service.schemas.cameras import Intrinsics

__all__ = ["MapName", "OutputSize", "ResponseFormat", "EncodedMap", "EncodedMaps", "Previews", "Timings", "InferencePublic", "META_HEADER"]

META_HEADER = "X-GfM-Meta"


class MapName(str, Enum):
    gamma = "gamma"
    depth = "depth"
    height = "height"
    valid = "valid"


class OutputSize(str, Enum):
    model = "model"
    input = "input"


class ResponseFormat(str, Enum):
    json = "json"
    npz = "npz"


class EncodedMap(BaseModel):
    dtype: str
    shape: list[int]
    npy_b64: str


class EncodedMaps(BaseModel):
    """Requested maps, ``(H, W)`` at the output size: gamma (1), depth (m, z-depth),
    height above the road (m), valid (bool: finite road-plane depth)."""

    gamma: EncodedMap | None = None
    depth: EncodedMap | None = None
    height: EncodedMap | None = None
    valid: EncodedMap | None = None


class Previews(BaseModel):
    """Colourised PNG previews (base64), when asked for."""

    gamma: str | None = None
    depth: str | None = None
    height: str | None = None


class Timings(BaseModel):
    decode_ms: float
    preprocess_ms: float
    forward_ms: float
    postprocess_ms: float
    total_ms: float


class InferencePublic(BaseModel):
    model_version: int
    model_sha256: str
    model_trained: bool = Field(description="false while the base model is an untrained init")
    camera_id: str | None
    normal: list[float] = Field(description="unit road normal, camera frame, pointing up")
    camera_height: float
    static_mask_applied: bool = Field(False, description="the camera's static mask (PUT /v1/cameras/{id} static_mask) "
                                      "was applied: its pixels are not valid and have no depth or height")
    intrinsics: Intrinsics = Field(description="intrinsics at the output size")
    width: int
    height: int
    maps: EncodedMaps | None = None
    previews: Previews | None = None
    timings: Timings
