"""Shared schema pieces: the error envelope and finite-float types."""

from __future__ import annotations

from typing import Annotated, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ErrorDetail", "ErrorResponse", "FiniteFloat", "PositiveFloat", "ListPublic", "Strict", "MAX_ID", "DbId",
           "MAX_STEPS", "MAX_DIM", "MAX_TIMESTAMP"]

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]

MAX_ID = 2**63 - 1
"""Largest id SQLite can hold (a signed 64-bit INTEGER): larger ones are a 422, not an overflow."""
DbId = Annotated[int, Field(ge=1, le=MAX_ID)]
MAX_STEPS = 10_000_000
"""Schema bound of any step count (the service limit ``Settings.max_steps`` is usually lower)."""
MAX_DIM = 65536
"""Largest image width or height anywhere in the API (pixels)."""
MAX_TIMESTAMP = 1e12
"""Largest |timestamp| in seconds (about 31,700 years)."""

T = TypeVar("T")


class Strict(BaseModel):
    """Base for request bodies: unknown fields are an error, not silently dropped."""

    model_config = ConfigDict(extra="forbid")


class ErrorDetail(BaseModel):
    code: str
    message: str


class ErrorResponse(BaseModel):
    error: ErrorDetail


class ListPublic(BaseModel, Generic[T]):
    data: list[T]
    count: int


ERROR_RESPONSES: dict[int | str, dict[str, object]] = {
    code: {"model": ErrorResponse} for code in (400, 401, 403, 404, 409, 413, 422, 429, 500, 503, 507)
}
