"""Plain image folders and videos as clips: they carry no calibration, so the caller gives
intrinsics and camera height."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from adaptation.data.clip import Clip
from adaptation.data.images import _check_sizes, _list_images, read_video_frames
from adaptation.data.validate import ClipError, _check_height


def _read_folder(root: Path, K_override: np.ndarray | None, h_override: float | None) -> Clip:
    frames = _list_images(root)
    if K_override is None:
        raise ClipError(f"{root}: a plain image folder needs intrinsics (fx, fy, cx, cy) from the caller")
    if h_override is None:
        raise ClipError(f"{root}: a plain image folder needs camera_height from the caller")
    w, h = _check_sizes(frames)
    return Clip(root=root, source="folder", frame_paths=tuple(frames), K=K_override, width=w, height=h,
                camera_height=_check_height(h_override), provenance={"layout": "image-folder", "path": str(root)})


def _read_video(path: Path, K_override: np.ndarray | None, h_override: float | None) -> Clip:
    if K_override is None:
        raise ClipError(f"{path}: a video needs intrinsics (fx, fy, cx, cy) from the caller")
    if h_override is None:
        raise ClipError(f"{path}: a video needs camera_height from the caller")
    images = read_video_frames(path)
    h, w = images[0].shape[:2]
    return Clip(root=path, source="video", frame_paths=tuple(Path(f"{path}#{i:06d}") for i in range(len(images))),
                K=K_override, width=w, height=h, camera_height=_check_height(h_override),
                provenance={"layout": "video", "path": str(path)}, images=tuple(images))
