"""Two-view geometry helpers: rigid transforms, angles, input checks, triangulation."""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["angle_deg", "check_inputs", "rigid", "rotation_angle_deg", "triangulate"]


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def check_inputs(frame_a: np.ndarray, frame_b: np.ndarray, K: np.ndarray, normal_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(frame_a), np.asarray(frame_b)
    if a.ndim not in (2, 3) or a.shape != b.shape:
        raise ValueError(f"frames: expected two (H, W, 3) images of one size, got {a.shape} and {b.shape}")
    K = np.ascontiguousarray(K, dtype=np.float64)  # OpenCV's USAC finds no model for a row-padded K (a 3x3 view of a 3x4 P)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K: expected finite (3, 3) intrinsics with fx, fy > 0, got {K.shape}")
    n = np.asarray(normal_ref, dtype=np.float64).reshape(-1)
    if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
        raise ValueError(f"normal_ref: expected a finite non-zero (3,) vector, got {np.shape(normal_ref)}")
    return K, n / np.linalg.norm(n)


def triangulate(K: np.ndarray, R: np.ndarray, t: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(M, 3)`` in frame a (in the unit of t) and a bool mask of those in front of both cameras."""
    P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = K @ np.hstack([R, t.reshape(3, 1)])
    X = cv2.triangulatePoints(P0, P1, pa.T.astype(np.float64), pb.T.astype(np.float64))  # 4 x M
    with np.errstate(divide="ignore", invalid="ignore"):
        Xa = (X[:3] / X[3]).T
    Xb = Xa @ R.T + t.reshape(1, 3)
    front = np.isfinite(Xa).all(axis=1) & (Xa[:, 2] > 0) & (Xb[:, 2] > 0)
    return Xa, front
