"""ClipError, MIN_FRAMES and the checks every clip value passes (K, camera height, normal, poses, timestamps).

One place for them so that clip.json, KITTI files, the caller's arguments and :func:`write_clip`
reject a bad value with the same message.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

MIN_FRAMES = 3


class ClipError(ValueError):
    """A clip on disk (or the data passed to write one) is missing, malformed or inconsistent."""


def _intrinsics_matrix(intrinsics: Sequence[float] | np.ndarray) -> np.ndarray:
    a = _floats(intrinsics, "intrinsics")
    if a.shape == (4,):
        fx, fy, cx, cy = a
        a = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return _check_K(a, "intrinsics")


def _floats(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array, or ClipError naming the field (not numpy's bare message)."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ClipError(f"{name}: expected numbers, got {value!r:.80}") from exc


def _check_K(K: Any, name: str) -> np.ndarray:
    K = _floats(K, name)
    if K.shape != (3, 3):
        raise ClipError(f"{name}: expected a 3x3 matrix or (fx, fy, cx, cy), got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ClipError(f"{name}: non-finite values")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ClipError(f"{name}: focal lengths must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise ClipError(f"{name}: last row must be [0, 0, 1] and K[1, 0] = 0, got {K.tolist()}")
    return K


def _check_height(h: Any) -> float:
    try:
        h = float(h)
    except (TypeError, ValueError) as exc:
        raise ClipError(f"camera_height must be a number, got {h!r}") from exc
    if not np.isfinite(h) or h <= 0:
        raise ClipError(f"camera_height must be a finite number > 0 metres, got {h}")
    return h


def _check_normal(n: Any) -> np.ndarray:
    n = _floats(n, "normal_ref")
    if n.shape != (3,) or not np.all(np.isfinite(n)) or abs(np.linalg.norm(n) - 1.0) > 1e-3:
        raise ClipError(f"normal_ref must be a finite unit 3-vector, got {n.tolist()}")
    return n


def _check_poses(poses: Any, n: int) -> np.ndarray | None:
    if poses is None:
        return None
    p = _floats(poses, "poses")
    if p.shape != (n, 4, 4):
        raise ClipError(f"poses: expected shape ({n}, 4, 4) (one camera-to-world pose per frame), got {p.shape}")
    if not np.all(np.isfinite(p)):
        bad = int(np.nonzero(~np.all(np.isfinite(p), axis=(1, 2)))[0][0])
        raise ClipError(f"poses: non-finite values in pose {bad}")
    R = p[:, :3, :3]
    err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
    if np.any(err > 1e-3) or not np.allclose(p[:, 3], [0.0, 0.0, 0.0, 1.0]):
        bad = int(np.argmax(err))
        raise ClipError(f"poses: pose {bad} is not a rigid transform (rotation error {err[bad]:.2g})")
    return p


def _check_timestamps(ts: Any, n: int) -> np.ndarray | None:
    if ts is None:
        return None
    t = _floats(ts, "timestamps")
    if t.shape != (n,):
        raise ClipError(f"timestamps: expected {n} values, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ClipError("timestamps must be finite and strictly increasing")
    return t
