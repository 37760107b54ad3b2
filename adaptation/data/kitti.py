"""A KITTI odometry sequence (calib.txt, image_2/, optional poses.txt, times.txt, depth_velodyne/) as a clip."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from adaptation.data.clip import Clip
from adaptation.data.images import _check_sizes, _list_images
from adaptation.data.validate import ClipError, _check_height, _check_K, _check_poses, _check_timestamps
from models.geometry import LEVEL_NORMAL

KITTI_CAMERA_HEIGHT = 1.65


def _read_kitti(root: Path, K_override: np.ndarray | None, h_override: float | None) -> Clip:
    frames = _list_images(root / "image_2")
    w, h = _check_sizes(frames)
    P2 = _kitti_P2(root / "calib.txt") if K_override is None or (root / "poses.txt").is_file() else None
    K = K_override if K_override is not None else _check_K(P2[:, :3], "calib.txt P2")
    poses = None
    if (root / "poses.txt").is_file():
        if P2 is None:
            raise ClipError(f"{root / 'calib.txt'}: needed to place image_2 relative to the cam0 poses")
        rows = _load_table(root / "poses.txt", 12, "poses.txt")
        poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
        poses[:, :3, :] = rows.reshape(-1, 3, 4)
        # P2 = K [I | t]: camera 2 coordinates are cam0 coordinates + t.
        T_cam0_cam2 = np.eye(4)
        T_cam0_cam2[:3, 3] = -np.linalg.solve(P2[:, :3], P2[:, 3])
        poses = _check_poses(poses, len(frames)) @ T_cam0_cam2
    ts = None
    if (root / "times.txt").is_file():
        ts = _check_timestamps(_load_table(root / "times.txt", 1, "times.txt")[:, 0], len(frames))
    depth_dir = root / "depth_velodyne"
    gt = tuple((depth_dir / p.name) if (depth_dir / p.name).is_file() else None for p in frames)
    return Clip(root=root, source="kitti", frame_paths=tuple(frames), K=K, width=w, height=h,
                camera_height=_check_height(KITTI_CAMERA_HEIGHT if h_override is None else h_override),
                poses=poses, timestamps=ts, normal_ref=np.array(LEVEL_NORMAL), pitch_deg=0.0, roll_deg=0.0,
                gt_paths=gt if any(p is not None for p in gt) else None,
                provenance={"layout": "kitti-odometry", "path": str(root)})


def _load_table(path: Path, cols: int, name: str) -> np.ndarray:
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise ClipError(f"{name}: not a numeric table ({exc})") from exc
    if rows.shape[1] != cols:
        raise ClipError(f"{name}: expected {cols} numbers per line, got {rows.shape[1]}")
    return rows


def _kitti_P2(path: Path) -> np.ndarray:
    if not path.is_file():
        raise ClipError(f"KITTI layout without calibration: {path} is missing")
    for line in path.read_text().splitlines():
        key, _, vals = line.partition(":")
        if key.strip() == "P2":
            try:
                v = np.array([float(x) for x in vals.split()])
            except ValueError as exc:
                raise ClipError(f"{path}: P2 is not numeric") from exc
            if v.size != 12 or not np.all(np.isfinite(v)):
                raise ClipError(f"{path}: P2 must hold 12 finite numbers, got {v.size}")
            return v.reshape(3, 4)
    raise ClipError(f"{path}: no 'P2:' line (intrinsics of image_2)")
