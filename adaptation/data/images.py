"""Frame files: the one image reader, video decoding, and listing and sizing a folder's images.

Every layout reads its frames through here, so a frame decodes the same whichever layout holds it.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from adaptation.data.validate import MIN_FRAMES, ClipError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """An image file (any format OpenCV reads) as ``(H, W, 3)`` uint8 RGB.

    Raises:
        ClipError: the file is missing or cannot be decoded.
    """
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ClipError(f"cannot decode image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_video_frames(path: str | os.PathLike) -> list[np.ndarray]:
    """Every frame of a video file (OpenCV's decoders) as read-only ``(H, W, 3)`` uint8 RGB.

    Raises:
        ClipError: OpenCV cannot open it, fewer than 3 frames decode, or the size changes.
    """
    cap = cv2.VideoCapture(str(path))
    frames: list[np.ndarray] = []
    try:
        if not cap.isOpened():
            raise ClipError(f"{path}: OpenCV cannot open this video")
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            if frames and rgb.shape != frames[0].shape:
                raise ClipError(f"{path}: frame {len(frames)} is {rgb.shape[1]}x{rgb.shape[0]}, frame 0 "
                                f"{frames[0].shape[1]}x{frames[0].shape[0]}")
            rgb.flags.writeable = False
            frames.append(rgb)
    finally:
        cap.release()
    if len(frames) < MIN_FRAMES:
        raise ClipError(f"{path}: a clip needs at least {MIN_FRAMES} frames, {len(frames)} decoded")
    return frames


def _list_images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise ClipError(f"image folder {folder} does not exist")
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file())
    if len(frames) < MIN_FRAMES:
        raise ClipError(f"{folder}: a clip needs at least {MIN_FRAMES} frames, found {len(frames)}")
    return frames


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG header, or by decoding other formats."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
    except OSError as exc:
        raise ClipError(f"cannot read image {path} ({exc})") from exc
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        if len(head) < 24 or head[12:16] != b"IHDR":
            raise ClipError(f"{path}: corrupt PNG header")
        w, h = struct.unpack(">II", head[16:24])
        return int(w), int(h)
    if path.suffix.lower() == ".png":
        raise ClipError(f"{path}: not a PNG file (bad signature)")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ClipError(f"{path}: cannot decode image")
    return img.shape[1], img.shape[0]


def _check_sizes(frames: Sequence[Path]) -> tuple[int, int]:
    sizes = [_image_size(p) for p in frames]
    if len(set(sizes)) != 1:
        bad = next(i for i, s in enumerate(sizes) if s != sizes[0])
        raise ClipError(f"mixed image sizes: {frames[0].name} is {sizes[0][0]}x{sizes[0][1]}, "
                        f"{frames[bad].name} is {sizes[bad][0]}x{sizes[bad][1]}")
    if min(sizes[0]) <= 0:
        raise ClipError(f"{frames[0]}: empty image")
    return sizes[0]
