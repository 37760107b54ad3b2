"""Shared schema pieces: the error envelope and the float types every float input uses."""

from __future__ import annotations

from typing import Annotated, Generic, TypeVar

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field

__all__ = ["ErrorDetail", "ErrorResponse", "FiniteFloat", "PositiveFloat", "ListPublic", "Strict", "MAX_ID", "DbId",
           "MAX_STEPS", "MAX_DIM", "MAX_TIMESTAMP", "fits_float32"]

_F32 = np.finfo(np.float32)
FLOAT32_MAX = float(_F32.max)
FLOAT32_TINY = float(_F32.tiny)  # the smallest normal float32, about 1.18e-38


def fits_float32(value: float) -> float:
    """``value`` when float32 (the precision the model computes in) keeps it: finite there, and
    a non-zero value no smaller than the smallest normal float32. ``1e-300`` would become 0
    there and ``1e39`` infinity, so a bound checked in float64 alone would pass both.

    Example:
        >>> fits_float32(1e-300)
        Traceback (most recent call last):
        ...
        ValueError: 1e-300 does not survive float32 (the model's precision): non-zero magnitudes must be in [1.1754943508222875e-38, 3.4028234663852886e+38]
    """
    if abs(value) > FLOAT32_MAX or (value != 0 and abs(value) < FLOAT32_TINY):
        raise ValueError(f"{value!r} does not survive float32 (the model's precision): non-zero magnitudes must be in "
                         f"[{FLOAT32_TINY!r}, {FLOAT32_MAX!r}]")
    return value


FiniteFloat = Annotated[float, Field(allow_inf_nan=False), AfterValidator(fits_float32)]
"""Every float the API takes: finite, and checked in float32 as well as float64 (:func:`fits_float32`)."""
PositiveFloat = Annotated[FiniteFloat, Field(gt=0)]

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
