"""Images in and out of the networks: the one resize, the one tensor conversion, PNG bytes.

Convention:
    Images are ``(H, W, 3)`` uint8 **RGB** numpy arrays, channels last. Tensors handed to a
    network are ``(1, 3, H, W)`` float32 in ``[0, 1]``. Resizing pairs with
    :func:`models.camera.scale_intrinsics` (same pixel-centre mapping).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from models.checks import GeometryInputError

__all__ = ["check_rgb", "image_tensor", "png_bytes", "resize_rgb"]


def check_rgb(image: np.ndarray, name: str = "image") -> None:
    """Raise :class:`GeometryInputError` unless ``image`` is ``(H, W, 3)`` uint8."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise GeometryInputError(f"{name}: expected (H, W, 3) uint8 RGB, got {got}")


def resize_rgb(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize an ``(H, W, 3)`` image to ``(height, width, 3)``, the one resize used to feed a
    model (training, evaluation, ``gfm predict`` and the service).

    Area filter when either side shrinks, bilinear otherwise; returns ``img`` itself when the
    size already matches.

    Example:
        >>> resize_rgb(np.zeros((4, 8, 3), np.uint8), 4, 2).shape
        (2, 4, 3)
    """
    if img.shape[1] == width and img.shape[0] == height:
        return img
    down = width < img.shape[1] or height < img.shape[0]
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)


def image_tensor(image: np.ndarray) -> torch.Tensor:
    """``(H, W, 3)`` uint8 RGB -> ``(1, 3, H, W)`` float32 in ``[0, 1]``.

    Example:
        >>> image_tensor(np.full((2, 4, 3), 255, np.uint8)).shape
        torch.Size([1, 3, 2, 4])
    """
    check_rgb(image)
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div(255.0)[None]


def png_bytes(img: np.ndarray) -> bytes:
    """Encode an ``(H, W, 3)`` uint8 **BGR** image (as OpenCV and :mod:`models.visualize`
    make them) or an ``(H, W)`` uint8 image as PNG."""
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        got = f"{img.dtype} {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
        raise GeometryInputError(f"image: expected (H, W, 3) or (H, W) uint8 to encode as PNG, got {got}")
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise GeometryInputError(f"image: PNG encoding failed for {img.dtype} {img.shape}")
    return buf.tobytes()
