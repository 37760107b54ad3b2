"""The gfm clip directory (clip.json, frames/, gt/; described in ``adaptation/data/clips.py``).

Its writer and its reader side by side: both follow :data:`CLIP_FORMAT` and the same checks, so
what :func:`write_clip` writes :func:`read_clip` reads back unchanged.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Protocol, Sequence

import cv2
import numpy as np

from adaptation.data.clip import Clip
from adaptation.data.images import _check_sizes, _list_images
from adaptation.data.validate import (MIN_FRAMES, ClipError, _check_height, _check_K, _check_normal, _check_poses,
                                      _check_timestamps, _floats)

CLIP_FORMAT = "gfm-clip/1"
CLIP_JSON_HELP = (
    'a gfm clip.json is a JSON object {"format": "gfm-clip/1", "width": W, "height": H, "n_frames": N, '
    '"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (pixels of the W x H frames), "camera_height": metres} with '
    'optional "poses" (N camera-to-world 4x4), "timestamps", "pitch_deg", "roll_deg", "normal_ref", '
    '"gamma_range", beside frames/000000.png ... (the layout gfm synth writes, see adaptation/data/clips.py); '
    "a folder of images without clip.json is read as a plain image folder with the caller's intrinsics"
)
"""What :func:`read_clip` says a hand-written clip.json must contain."""


class RenderedFrame(Protocol):
    """What write_clip needs from a frame with ground truth (e.g. synthetic.SyntheticFrame)."""

    image: np.ndarray
    depth: np.ndarray
    gamma: np.ndarray
    height: np.ndarray
    valid: np.ndarray
    normal: np.ndarray
    camera_height: float
    pose: np.ndarray
    K: np.ndarray


def write_clip(
    path: str | os.PathLike,
    frames: Sequence[np.ndarray | RenderedFrame],
    *,
    K: np.ndarray | None = None,
    camera_height: float | None = None,
    poses: np.ndarray | None = None,
    timestamps: Sequence[float] | None = None,
    normal_ref: Sequence[float] | None = None,
    pitch_deg: float | None = None,
    roll_deg: float | None = None,
    gamma_range: tuple[float, float] | None = None,
    domain: str | None = None,
    provenance: dict | None = None,
    ground_truth: bool = True,
    overwrite: bool = False,
) -> Path:
    """Write a gfm clip directory atomically (temp directory beside it, then rename).

    Args:
        path: the clip directory to create.
        frames: (H, W, 3) uint8 RGB images, or rendered frames (image, depth, gamma, height,
            valid, normal, camera_height, pose, K) whose K / camera_height / poses / ground
            truth are used unless given explicitly.
        K: (3, 3) intrinsics (required for plain images).
        camera_height: metres (required for plain images).
        poses: (N, 4, 4) camera-to-world, optional.
        timestamps: (N,) seconds, optional.
        normal_ref, pitch_deg, roll_deg, gamma_range, domain, provenance: optional metadata.
        ground_truth: write gt/*.npz for rendered frames.
        overwrite: replace an existing directory (else ClipError if it exists).

    Return:
        the clip directory.
    """
    dest = Path(path)
    if len(frames) < MIN_FRAMES:
        raise ClipError(f"a clip needs at least {MIN_FRAMES} frames, got {len(frames)}")
    rendered = hasattr(frames[0], "image")
    images = [np.asarray(f.image if rendered else f) for f in frames]
    h, w = images[0].shape[:2]
    for i, img in enumerate(images):
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ClipError(f"frame {i}: expected (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        if img.shape[:2] != (h, w):
            raise ClipError(f"frame {i}: size {img.shape[1]}x{img.shape[0]} differs from frame 0 ({w}x{h})")
    if rendered:
        K = frames[0].K if K is None else K
        camera_height = float(np.mean([f.camera_height for f in frames])) if camera_height is None else camera_height
        poses = np.stack([f.pose for f in frames]) if poses is None else poses
    if K is None or camera_height is None:
        raise ClipError("write_clip needs K and camera_height for plain images")
    K = _check_K(K, "K")
    camera_height = _check_height(camera_height)
    poses = _check_poses(poses, len(images))
    ts = _check_timestamps(timestamps, len(images))
    if dest.exists() and not overwrite:
        raise ClipError(f"{dest} already exists (pass overwrite=True to replace it)")

    meta: dict = {"format": CLIP_FORMAT, "width": w, "height": h, "n_frames": len(images),
                  "K": K.tolist(), "camera_height": camera_height}
    optional = {"normal_ref": None if normal_ref is None else [float(v) for v in normal_ref],
                "pitch_deg": pitch_deg, "roll_deg": roll_deg,
                "gamma_range": None if gamma_range is None else [float(v) for v in gamma_range],
                "poses": None if poses is None else poses.tolist(),
                "timestamps": None if ts is None else ts.tolist(),
                "domain": domain, "provenance": provenance}
    meta.update({k: v for k, v in optional.items() if v is not None})

    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.parent / f".{dest.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        (tmp / "frames").mkdir(parents=True)
        for i, img in enumerate(images):
            if not cv2.imwrite(str(tmp / "frames" / f"{i:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise ClipError(f"frame {i}: OpenCV could not write the PNG")
        if rendered and ground_truth:
            (tmp / "gt").mkdir()
            for i, f in enumerate(frames):
                np.savez_compressed(tmp / "gt" / f"{i:06d}.npz", depth=np.asarray(f.depth, np.float32),
                                    gamma=np.asarray(f.gamma, np.float32), height=np.asarray(f.height, np.float32),
                                    valid=np.asarray(f.valid, bool), normal=np.asarray(f.normal, np.float64))
        with open(tmp / "clip.json", "w") as fh:
            json.dump(meta, fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
        old = None
        if dest.exists():
            old = dest.parent / f".{dest.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(dest, old)
        os.rename(tmp, dest)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def _read_gfm(root: Path, K_override: np.ndarray | None, h_override: float | None) -> Clip:
    try:
        meta = json.loads((root / "clip.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ClipError(f"{root / 'clip.json'}: not readable JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise ClipError(f"{root / 'clip.json'}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != CLIP_FORMAT:
        said = "has no \"format\"" if "format" not in meta else f"format {meta['format']!r}"
        raise ClipError(f"{root / 'clip.json'}: {said}, expected {CLIP_FORMAT!r}; {CLIP_JSON_HELP}")
    frames = _list_images(root / "frames")
    n = meta.get("n_frames", len(frames))
    if n != len(frames):
        raise ClipError(f"{root}: clip.json says {n!r} frames, frames/ holds {len(frames)}")
    w, h = _check_sizes(frames)
    if (meta.get("width"), meta.get("height")) != (w, h):
        raise ClipError(f"{root}: clip.json says width {meta.get('width')!r}, height {meta.get('height')!r}; images are {w}x{h}")
    if "K" not in meta and K_override is None:
        raise ClipError(f"{root / 'clip.json'}: no intrinsics 'K'")
    K = K_override if K_override is not None else _check_K(meta["K"], "clip.json K")
    if "camera_height" not in meta and h_override is None:
        raise ClipError(f"{root / 'clip.json'}: no 'camera_height'")
    hc = _check_height(h_override if h_override is not None else meta["camera_height"])
    gt = tuple((root / "gt" / f"{p.stem}.npz") if (root / "gt" / f"{p.stem}.npz").is_file() else None for p in frames)
    gr = meta.get("gamma_range")
    if gr is not None:
        gr = _floats(gr, "clip.json gamma_range")
        if gr.shape != (2,) or not np.all(np.isfinite(gr)) or gr[0] >= gr[1]:
            raise ClipError(f"clip.json gamma_range: expected [min, max] with min < max, got {gr.tolist()}")
    provenance = meta.get("provenance") or {}
    if not isinstance(provenance, dict):
        raise ClipError(f"clip.json provenance: expected a JSON object, got {type(provenance).__name__}")
    return Clip(root=root, source="gfm", frame_paths=tuple(frames), K=K, width=w, height=h, camera_height=hc,
                poses=_check_poses(meta.get("poses"), len(frames)),
                timestamps=_check_timestamps(meta.get("timestamps"), len(frames)),
                normal_ref=None if meta.get("normal_ref") is None else _check_normal(meta["normal_ref"]),
                pitch_deg=_optional_angle(meta, "pitch_deg"), roll_deg=_optional_angle(meta, "roll_deg"),
                gamma_range=None if gr is None else (float(gr[0]), float(gr[1])),
                gt_paths=gt if any(p is not None for p in gt) else None,
                domain=meta.get("domain"), provenance=dict(provenance))


def _optional_angle(meta: dict, key: str) -> float | None:
    value = meta.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ClipError(f"clip.json {key}: expected a finite number of degrees, got {value!r}")
    return float(value)
