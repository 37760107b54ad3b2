"""Per-frame ground truth: :class:`GroundTruth` and its two files (gfm npz, KITTI depth PNG).

Apart from the layout readers so that :meth:`Clip.load_ground_truth` needs neither of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from adaptation.data.validate import ClipError


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of one frame.

    Attributes:
        depth: (H, W) float32 z-depth, metres, 0 where not valid.
        gamma: (H, W) float32 gamma, or None (e.g. KITTI LiDAR has depth only).
        valid: (H, W) bool.
        height: (H, W) float32 height above the road plane, or None.
        normal: (3,) unit road normal in the camera frame (up), or None.
    """

    depth: np.ndarray
    gamma: np.ndarray | None
    valid: np.ndarray
    height: np.ndarray | None = None
    normal: np.ndarray | None = None


def _read_gt_npz(path: Path, shape: tuple[int, int]) -> GroundTruth:
    try:
        with np.load(path) as z:
            depth = z["depth"].astype(np.float32)
            valid = z["valid"].astype(bool)
            gamma = z["gamma"].astype(np.float32) if "gamma" in z else None
            height = z["height"].astype(np.float32) if "height" in z else None
            normal = z["normal"].astype(np.float64) if "normal" in z else None
    except (OSError, KeyError, ValueError) as exc:
        raise ClipError(f"{path}: unreadable ground truth ({exc})") from exc
    if depth.shape != shape or valid.shape != shape:
        raise ClipError(f"{path}: ground truth shape {depth.shape}, images are {shape}")
    return GroundTruth(depth=depth, gamma=gamma, valid=valid, height=height, normal=normal)


def _read_kitti_depth(path: Path, shape: tuple[int, int]) -> GroundTruth:
    raw = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
    if raw is None or raw.dtype != np.uint16:
        raise ClipError(f"{path}: expected a uint16 depth PNG")
    if raw.shape != shape:
        raise ClipError(f"{path}: depth map is {raw.shape[1]}x{raw.shape[0]}, images are {shape[1]}x{shape[0]}")
    depth = raw.astype(np.float32) / 256.0
    return GroundTruth(depth=depth, gamma=None, valid=raw > 0)
