"""The one entry for reading: :func:`clip_layout` tells the layout, :func:`read_clip` hands the
path to that layout's reader."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from adaptation.data.clip import Clip
from adaptation.data.gfm_layout import _read_gfm
from adaptation.data.images import VIDEO_EXTENSIONS
from adaptation.data.kitti import _read_kitti
from adaptation.data.uncalibrated import _read_folder, _read_video
from adaptation.data.validate import ClipError, _intrinsics_matrix


def read_clip(
    path: str | os.PathLike,
    *,
    intrinsics: Sequence[float] | np.ndarray | None = None,
    camera_height: float | None = None,
) -> Clip:
    """Open a clip directory or video, auto-detecting its layout, and check what it holds.

    Layouts (:func:`clip_layout`): a gfm clip (clip.json); a KITTI odometry sequence
    (calib.txt + image_2/, optional poses.txt, times.txt, depth_velodyne/); a plain folder of
    images, or a video file (both need ``intrinsics`` and ``camera_height``; a video is
    decoded into memory here).

    Args:
        path: the directory or video file.
        intrinsics: (fx, fy, cx, cy) or a (3, 3) K; overrides stored intrinsics.
        camera_height: metres; overrides the stored value (KITTI default 1.65 m).

    Return:
        Clip (images are not decoded yet; their headers are checked).

    Raises:
        ClipError: missing directory or calibration, fewer than 3 frames, mixed image
            sizes, unreadable images, bad poses/timestamps, non-positive focal or height.
    """
    root = Path(path)
    layout = clip_layout(root)
    K_override = None if intrinsics is None else _intrinsics_matrix(intrinsics)
    if layout == "gfm":
        clip = _read_gfm(root, K_override, camera_height)
    elif layout == "kitti":
        clip = _read_kitti(root, K_override, camera_height)
    elif layout == "video":
        clip = _read_video(root, K_override, camera_height)
    else:
        clip = _read_folder(root, K_override, camera_height)
    return clip


def clip_layout(path: str | os.PathLike) -> str:
    """The layout :func:`read_clip` reads ``path`` as: "gfm", "kitti", "folder" or "video".

    "folder" and "video" carry no calibration: the caller gives intrinsics and camera height.

    Raises:
        ClipError: ``path`` is neither a directory nor a file with a video extension.
    """
    root = Path(path)
    if root.is_file() and root.suffix.lower() in VIDEO_EXTENSIONS:
        return "video"
    if not root.is_dir():
        if root.is_file():
            raise ClipError(f"{root}: not a clip directory nor a video ({', '.join(VIDEO_EXTENSIONS)})")
        raise ClipError(f"clip directory {root} does not exist")
    if (root / "clip.json").is_file():
        return "gfm"
    if (root / "calib.txt").is_file() or (root / "image_2").is_dir():
        return "kitti"
    return "folder"
