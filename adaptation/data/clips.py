"""Clips on disk: the gfm clip format (writer and reader), KITTI odometry, image folders and videos.

A gfm clip is a directory::

    clip.json            {"format": "gfm-clip/1", "width", "height", "n_frames", "K" (3x3),
                          "camera_height", optional "normal_ref", "pitch_deg", "roll_deg",
                          "gamma_range" [min, max], "poses" (N x 4x4 camera-to-world),
                          "timestamps" (N), "domain", "provenance" {...}}
    frames/000000.png    ordered RGB frames (stored by OpenCV, i.e. BGR on disk)
    gt/000000.npz        optional ground truth: depth, gamma, height, valid, normal

A plain folder of images (sorted by name) or a video file (any container OpenCV decodes:
``.mp4``, ``.avi``, ...) is a clip too when the caller gives its intrinsics and camera height
(``read_clip(path, intrinsics=..., camera_height=...)``; ``gfm adapt --fx ...``).

Convention:
    Images are (H, W, 3) uint8 RGB, channels-last. K is (3, 3) in pixels of those images,
    pixel centres at integer coordinates. Poses are camera-to-world 4x4 in an OpenCV camera
    frame (x right, y down, z forward). Depth is z-depth in metres, 0 = no measurement.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol, Sequence

import cv2
import numpy as np

from models.camera import scale_intrinsics
from models.geometry import LEVEL_NORMAL
from models.images import resize_rgb

CLIP_FORMAT = "gfm-clip/1"
KITTI_CAMERA_HEIGHT = 1.65
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
CLIP_JSON_HELP = (
    'a gfm clip.json is a JSON object {"format": "gfm-clip/1", "width": W, "height": H, "n_frames": N, '
    '"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (pixels of the W x H frames), "camera_height": metres} with '
    'optional "poses" (N camera-to-world 4x4), "timestamps", "pitch_deg", "roll_deg", "normal_ref", '
    '"gamma_range", beside frames/000000.png ... (the layout gfm synth writes, see adaptation/data/clips.py); '
    "a folder of images without clip.json is read as a plain image folder with the caller's intrinsics"
)
"""What :func:`read_clip` says a hand-written clip.json must contain."""
MIN_FRAMES = 3


class ClipError(ValueError):
    """A clip on disk (or the data passed to write one) is missing, malformed or inconsistent."""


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


@dataclass(frozen=True)
class Clip:
    """A clip: ordered frames (loaded lazily) and their camera.

    Attributes:
        root: the clip directory.
        source: "gfm", "kitti", "folder" or "video".
        frame_paths: one image path per frame, in order (for a video: ``<video>#<index>``,
            names only; the frames are in ``images``).
        K: (3, 3) intrinsics for the stored image size.
        width, height: image size, pixels.
        camera_height: camera height above the road, metres.
        poses: (N, 4, 4) camera-to-world, or None.
        timestamps: (N,) seconds, or None.
        normal_ref: (3,) reference road normal in the camera frame, or None.
        pitch_deg, roll_deg: camera mounting angles if known.
        gamma_range: (min, max) if the clip states one.
        gt_paths: per-frame ground-truth files (npz for gfm, depth PNG for KITTI), or None.
        domain: domain name for synthetic clips.
        provenance: free-form description of where the clip came from.
        images: the decoded frames of a video (read-only), or None (frames load from files).
    """

    root: Path
    source: str
    frame_paths: tuple[Path, ...]
    K: np.ndarray
    width: int
    height: int
    camera_height: float
    poses: np.ndarray | None = None
    timestamps: np.ndarray | None = None
    normal_ref: np.ndarray | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    gamma_range: tuple[float, float] | None = None
    gt_paths: tuple[Path | None, ...] | None = None
    domain: str | None = None
    provenance: dict = field(default_factory=dict)
    images: tuple[np.ndarray, ...] | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.frame_paths)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    @property
    def has_ground_truth(self) -> bool:
        return self.gt_paths is not None and any(p is not None for p in self.gt_paths)

    def load_image(self, i: int) -> np.ndarray:
        """Frame i as (H, W, 3) uint8 RGB. Raises ClipError if unreadable or resized."""
        path = self.frame_paths[i]
        if self.images is not None:
            return self.images[i].copy()
        try:
            img = read_rgb(path)
        except ClipError as exc:
            raise ClipError(f"frame {i}: {exc}") from None
        if img.shape[:2] != (self.height, self.width):
            raise ClipError(f"frame {i}: {path} is {img.shape[1]}x{img.shape[0]}, clip is {self.width}x{self.height}")
        return img

    def load_ground_truth(self, i: int) -> GroundTruth | None:
        """Ground truth of frame i, or None when the frame has none."""
        if self.gt_paths is None or self.gt_paths[i] is None:
            return None
        path = self.gt_paths[i]
        if path.suffix == ".npz":
            return _read_gt_npz(path, (self.height, self.width))
        return _read_kitti_depth(path, (self.height, self.width))

    def frames(self, start: int, stop: int) -> Clip:
        """The sub-clip of frames ``start .. stop - 1`` (poses, timestamps and GT kept aligned).

        Raises ClipError when the range is empty, out of bounds or shorter than 3 frames.
        """
        if not 0 <= start < stop <= len(self) or stop - start < 3:
            raise ClipError(f"frames {start}..{stop - 1}: need at least 3 frames within 0..{len(self) - 1}")
        part = slice(start, stop)
        return replace(
            self,
            frame_paths=self.frame_paths[part],
            poses=None if self.poses is None else self.poses[part],
            timestamps=None if self.timestamps is None else self.timestamps[part],
            gt_paths=None if self.gt_paths is None else self.gt_paths[part],
            images=None if self.images is None else self.images[part],
        )


# ---------------------------------------------------------------------- image and intrinsics helpers
def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """An image file (any format OpenCV reads) as ``(H, W, 3)`` uint8 RGB.

    Raises:
        ClipError: the file is missing or cannot be decoded.
    """
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ClipError(f"cannot decode image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def load_resized(clip: Clip, i: int, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame i resized to (width, height) and its intrinsics: ((H, W, 3) uint8 RGB, (3, 3))."""
    return resize_rgb(clip.load_image(i), width, height), scale_intrinsics(clip.K, clip.size, (width, height))


# ---------------------------------------------------------------------- writing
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


# ---------------------------------------------------------------------- reading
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


def _read_gfm(root: Path, K_override, h_override) -> Clip:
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


def _read_kitti(root: Path, K_override, h_override) -> Clip:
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


def _read_folder(root: Path, K_override, h_override) -> Clip:
    frames = _list_images(root)
    if K_override is None:
        raise ClipError(f"{root}: a plain image folder needs intrinsics (fx, fy, cx, cy) from the caller")
    if h_override is None:
        raise ClipError(f"{root}: a plain image folder needs camera_height from the caller")
    w, h = _check_sizes(frames)
    return Clip(root=root, source="folder", frame_paths=tuple(frames), K=K_override, width=w, height=h,
                camera_height=_check_height(h_override), provenance={"layout": "image-folder", "path": str(root)})


def _read_video(path: Path, K_override, h_override) -> Clip:
    if K_override is None:
        raise ClipError(f"{path}: a video needs intrinsics (fx, fy, cx, cy) from the caller")
    if h_override is None:
        raise ClipError(f"{path}: a video needs camera_height from the caller")
    images = read_video_frames(path)
    h, w = images[0].shape[:2]
    return Clip(root=path, source="video", frame_paths=tuple(Path(f"{path}#{i:06d}") for i in range(len(images))),
                K=K_override, width=w, height=h, camera_height=_check_height(h_override),
                provenance={"layout": "video", "path": str(path)}, images=tuple(images))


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


# ---------------------------------------------------------------------- checks and parsing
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


def _intrinsics_matrix(intrinsics: Sequence[float] | np.ndarray) -> np.ndarray:
    a = _floats(intrinsics, "intrinsics")
    if a.shape == (4,):
        fx, fy, cx, cy = a
        a = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return _check_K(a, "intrinsics")


def _floats(value, name: str) -> np.ndarray:
    """``value`` as a float64 array, or ClipError naming the field (not numpy's bare message)."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ClipError(f"{name}: expected numbers, got {value!r:.80}") from exc


def _optional_angle(meta: dict, key: str) -> float | None:
    value = meta.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ClipError(f"clip.json {key}: expected a finite number of degrees, got {value!r}")
    return float(value)


def _check_K(K, name: str) -> np.ndarray:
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


def _check_height(h) -> float:
    try:
        h = float(h)
    except (TypeError, ValueError) as exc:
        raise ClipError(f"camera_height must be a number, got {h!r}") from exc
    if not np.isfinite(h) or h <= 0:
        raise ClipError(f"camera_height must be a finite number > 0 metres, got {h}")
    return h


def _check_normal(n) -> np.ndarray:
    n = _floats(n, "normal_ref")
    if n.shape != (3,) or not np.all(np.isfinite(n)) or abs(np.linalg.norm(n) - 1.0) > 1e-3:
        raise ClipError(f"normal_ref must be a finite unit 3-vector, got {n.tolist()}")
    return n


def _check_poses(poses, n: int) -> np.ndarray | None:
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


def _check_timestamps(ts, n: int) -> np.ndarray | None:
    if ts is None:
        return None
    t = _floats(ts, "timestamps")
    if t.shape != (n,):
        raise ClipError(f"timestamps: expected {n} values, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ClipError("timestamps must be finite and strictly increasing")
    return t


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
