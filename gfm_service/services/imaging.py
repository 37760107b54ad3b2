"""Image decoding at the API edge: hostile bytes in, ``(H, W, 3)`` uint8 RGB out.

Sizes are read from the header (Pillow's lazy open) before anything is decoded.

Convention:
    Decoded images are ``(H, W, 3)`` uint8 **RGB** numpy arrays, as :func:`models.predict.predict` takes them.
"""

from __future__ import annotations

import io
import warnings

import cv2
import numpy as np
from PIL import Image

from gfm_service.errors import BadInput

__all__ = ["decode_image", "image_header"]

_MAGIC = {b"\x89PNG\r\n\x1a\n": "png", b"\xff\xd8\xff": "jpeg"}
_PIL_FORMATS = {"png": "PNG", "jpeg": "JPEG"}


def _sniff(data: bytes) -> str | None:
    for magic, kind in _MAGIC.items():
        if data.startswith(magic):
            return kind
    return None


def image_header(data: bytes, max_pixels: int, name: str = "image") -> tuple[str, int, int]:
    """``(kind, width, height)`` of PNG/JPEG bytes from the header alone (Pillow's lazy
    open parses the IHDR / SOF marker and decodes no pixel), with the pixel limit applied.

    Raises:
        BadInput: empty, unsupported format, unreadable header, or more than ``max_pixels``.
    """
    if not data:
        raise BadInput(f"{name}: empty upload", code="empty_image")
    kind = _sniff(data)
    if kind is None:
        raise BadInput(f"{name}: unsupported format (PNG or JPEG expected)", code="unsupported_image")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=[_PIL_FORMATS[kind]]) as im:
                w, h = im.size
    except Image.DecompressionBombError:
        raise BadInput(f"{name}: declares more pixels than the limit of {max_pixels}", code="image_too_large") from None
    except (OSError, SyntaxError, ValueError) as e:  # Pillow: UnidentifiedImageError is an OSError
        raise BadInput(f"{name}: corrupt {kind.upper()} header ({e})", code="corrupt_image") from None
    if w <= 0 or h <= 0:
        raise BadInput(f"{name}: corrupt {kind.upper()} header (size {w}x{h})", code="corrupt_image")
    if w * h > max_pixels:
        raise BadInput(f"{name}: {w}x{h} exceeds the limit of {max_pixels} pixels", code="image_too_large")
    return kind, int(w), int(h)


def decode_image(data: bytes, max_pixels: int, name: str = "image",
                 expect_size: tuple[int, int] | None = None) -> np.ndarray:
    """Decode PNG/JPEG bytes to RGB uint8, rejecting anything else with a clear 4xx.

    The size is read from the header first (:func:`image_header`), so an image above
    ``max_pixels``, or not of ``expect_size`` = ``(width, height)`` when given, is refused
    before a single pixel is decoded (a 20000x20000 JPEG of 5 MB costs no memory).

    Raises:
        BadInput: empty, unsupported format, corrupt data, too many pixels, wrong size.
    """
    kind, w, h = image_header(data, max_pixels, name)
    if expect_size is not None and (w, h) != tuple(expect_size):
        raise BadInput(f"{name}: {w}x{h} but the camera's intrinsics are stated for {expect_size[0]}x{expect_size[1]}",
                       code="intrinsics_size_mismatch")
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise BadInput(f"{name}: corrupt {kind.upper()} data", code="corrupt_image")
    if img.shape[:2] != (h, w):
        raise BadInput(f"{name}: decodes to {img.shape[1]}x{img.shape[0]}, its header says {w}x{h}", code="corrupt_image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
