"""Corner tracking between two frames (grey levels, the road region, KLT forward-backward)."""

from __future__ import annotations

import cv2
import numpy as np

from adaptation.pose_estimation.config import PoseEstimationConfig

__all__ = ["gray", "road_roi", "track"]


def gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 3:
        return cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def road_roi(h: int, w: int, cfg: PoseEstimationConfig) -> np.ndarray:
    return cfg.road_region.mask(h, w)


def track(ga: np.ndarray, gb: np.ndarray, roi: np.ndarray, cfg: PoseEstimationConfig,
          scene: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Corners of ``ga`` tracked into ``gb``: ``(M, 2)`` and ``(M, 2)`` px, or None if no corner.
    Road corners come from ``roi``, the others from ``scene`` (``(H, W)`` bool; None: anywhere),
    and a track must end in ``scene`` too."""
    pts = []
    c_all = cv2.goodFeaturesToTrack(ga, cfg.max_corners, cfg.corner_quality, cfg.min_corner_distance_px,
                                    mask=None if scene is None else scene.astype(np.uint8) * 255, blockSize=5)
    if c_all is not None:
        pts.append(c_all.reshape(-1, 2))
    c_road = cv2.goodFeaturesToTrack(ga, cfg.road_max_corners, cfg.road_corner_quality, cfg.min_corner_distance_px,
                                     mask=roi.astype(np.uint8) * 255, blockSize=5)
    if c_road is not None:
        pts.append(c_road.reshape(-1, 2))
    if not pts:
        return None
    p0 = np.concatenate(pts).astype(np.float32)
    # drop near-duplicates between the two corner sets (same integer pixel)
    _, keep = np.unique(np.round(p0).astype(np.int64), axis=0, return_index=True)
    p0 = p0[np.sort(keep)].reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    win = (cfg.lk_window_px, cfg.lk_window_px)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(ga, gb, p0, None, winSize=win, maxLevel=cfg.lk_levels, criteria=crit)
    if p1 is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    p0r, st2, _ = cv2.calcOpticalFlowPyrLK(gb, ga, p1, None, winSize=win, maxLevel=cfg.lk_levels, criteria=crit)
    fb = np.linalg.norm((p0r - p0).reshape(-1, 2), axis=1)
    h, w = ga.shape
    q = p1.reshape(-1, 2)
    inside = (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    good = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < cfg.fb_max_error_px) & inside
    if scene is not None:  # a track that ends on the static mask follows the bonnet, not the road
        qi = np.clip(np.round(q).astype(np.int64), 0, [w - 1, h - 1])
        good &= scene[qi[:, 1], qi[:, 0]]
    return p0.reshape(-1, 2)[good].astype(np.float64), q[good].astype(np.float64)
