"""Response encodings: lossless float maps as ``.npy`` bytes (base64 in JSON) or one ``.npz``
archive, and pictures as base64 PNG.

A client reads a map in one call: ``np.load(io.BytesIO(base64.b64decode(s)))`` for JSON,
``np.load(io.BytesIO(body))[name]`` for the npz response.
"""

from __future__ import annotations

import base64
import io

import numpy as np

from gfm_service.schemas.inference import EncodedMap
from models.images import png_bytes

__all__ = ["decode_npy_b64", "encoded_map", "npy_b64", "npy_bytes", "npz_bytes", "png_b64"]


def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def npy_b64(arr: np.ndarray) -> str:
    return base64.b64encode(npy_bytes(arr)).decode("ascii")


def decode_npy_b64(text: str) -> np.ndarray:
    return np.load(io.BytesIO(base64.b64decode(text)), allow_pickle=False)


def npz_bytes(maps: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **{k: np.ascontiguousarray(v) for k, v in maps.items()})
    return buf.getvalue()


def png_b64(img: np.ndarray) -> str:
    """An OpenCV-order (BGR) or grey uint8 image as base64 PNG, as the JSON responses carry pictures."""
    return base64.b64encode(png_bytes(img)).decode("ascii")


def encoded_map(arr: np.ndarray) -> EncodedMap:
    """A map as the JSON responses carry it (dtype, shape, base64 ``.npy``)."""
    return EncodedMap(dtype=str(arr.dtype), shape=list(arr.shape), npy_b64=npy_b64(arr))
