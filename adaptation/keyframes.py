"""Keyframes by parallax: which frames of a clip form the triplets.

A camera creeping in traffic moves a few centimetres a frame: consecutive frames barely differ,
two-view geometry over them is ill-conditioned and the motion gate rejects them. As visual
odometry does, the triplets are then built from keyframes chosen by image motion: the next
keyframe is the first frame whose tracked corners moved far enough from the last one. At normal
driving speed every frame moves that far, so every frame is a keyframe and nothing changes.

Example:
    >>> import numpy as np
    >>> still = [np.full((64, 128, 3), 128, np.uint8)] * 4
    >>> select_keyframes(still, KeyframeConfig(max_gap=2))  # no texture: every max_gap-th frame
    [0, 2]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from adaptation.pose_estimation.tracking import gray
from models.static_mask import StaticMask

__all__ = ["KeyframeConfig", "select_keyframes"]


@dataclass(frozen=True)
class KeyframeConfig:
    """Thresholds of :func:`select_keyframes`.

    Attributes:
        min_parallax_px: median displacement of the tracked corners from the last keyframe (px,
            measured at ``width`` pixels wide) that makes a frame the next keyframe. 1.5: KITTI 04
            moves 2.9-5 px a frame at that width and the kitti-like synthetic drive (1 m a
            frame) 1.8-2.6, so both keep every frame; a drive at 0.25 m a frame keeps every
            third (1.9 px), one at 0.1 m every sixth. Not yet right for every rig: a camera
            2.5 m high on a wide lens (high-wide-potholes, 1.2 m a frame, far corners barely
            move) keeps 17 of 24 frames. At 1.0 px it keeps 21, but the creeping drive's keyframe
            steps then come out up to 20 % off (against 15 %).
        width: the frames are compared at this width (the aspect kept; smaller frames at their
            own, with the threshold scaled): cheap, and a threshold that means the same at
            every resolution.
        max_gap: a frame this many frames after the last keyframe becomes one whatever it
            moved, so a stopped car still yields (static) triplets for the motion gate to refuse.
    """

    min_parallax_px: float = 1.5
    width: int = 320
    max_gap: int = 10

    def __post_init__(self) -> None:
        if not (self.min_parallax_px >= 0 and self.width >= 32 and self.max_gap >= 1):
            raise ValueError("KeyframeConfig: min_parallax_px >= 0, width >= 32 and max_gap >= 1 required")


_CORNERS = {"maxCorners": 300, "qualityLevel": 0.01, "minDistance": 5}
"""Corners of a keyframe that are tracked into the next frames (cv2.goodFeaturesToTrack)."""


def _grey(frame: np.ndarray, width: int) -> np.ndarray:
    h, w = frame.shape[:2]
    return cv2.resize(gray(frame), (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def _median_displacement(corners: np.ndarray | None, ga: np.ndarray, gb: np.ndarray) -> float:
    """Median KLT displacement (px) of ``corners`` ``(M, 1, 2)`` float32 of ``ga`` tracked into
    ``gb``; 0 when there is nothing to track (no texture reads as no motion)."""
    if corners is None or len(corners) == 0:
        return 0.0
    moved, status, _ = cv2.calcOpticalFlowPyrLK(ga, gb, corners, None, winSize=(15, 15), maxLevel=3)
    ok = status.ravel() == 1
    if not ok.any():
        return 0.0
    return float(np.median(np.linalg.norm((moved - corners).reshape(-1, 2)[ok], axis=1)))


def select_keyframes(frames: Sequence[np.ndarray], cfg: KeyframeConfig = KeyframeConfig(),
                     static_mask: StaticMask | None = None) -> list[int]:
    """Indices of the keyframes of ``frames`` (``(H, W, 3)`` uint8 RGB), increasing, frame 0 first.

    Greedy: frame ``j`` becomes a keyframe when the median displacement of the last keyframe's
    corners tracked into it reaches ``cfg.min_parallax_px``, or ``cfg.max_gap`` frames have passed.
    Every pose mode uses them: estimated poses need the baseline, and the motion gate refuses
    steps of a few centimetres whatever the poses. No corner is taken on the camera's
    ``static_mask`` (a bonnet never moves).
    """
    if len(frames) == 0:
        return []
    width = min(cfg.width, frames[0].shape[1])
    threshold = cfg.min_parallax_px * width / cfg.width
    keys = [0]
    last = _grey(frames[0], width)
    scene = None if static_mask is None else (~static_mask.mask(*last.shape)).astype(np.uint8) * 255
    corners = cv2.goodFeaturesToTrack(last, mask=scene, **_CORNERS)
    for j in range(1, len(frames)):
        grey = _grey(frames[j], width)
        if j - keys[-1] >= cfg.max_gap or _median_displacement(corners, last, grey) >= threshold:
            keys.append(j)
            last, corners = grey, cv2.goodFeaturesToTrack(grey, mask=scene, **_CORNERS)
    return keys
