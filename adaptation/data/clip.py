""":class:`Clip`, a clip in memory whatever its layout on disk, and :func:`load_resized`.

What every layout reader returns and training, evaluation and the benchmarks take; it loads its
frames and ground truth through ``images`` and ``ground_truth``, never through a layout reader.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from adaptation.data.ground_truth import GroundTruth, _read_gt_npz, _read_kitti_depth
from adaptation.data.images import read_rgb
from adaptation.data.validate import ClipError
from models.camera import scale_intrinsics
from models.images import resize_rgb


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


def load_resized(clip: Clip, i: int, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame i resized to (width, height) and its intrinsics: ((H, W, 3) uint8 RGB, (3, 3))."""
    return resize_rgb(clip.load_image(i), width, height), scale_intrinsics(clip.K, clip.size, (width, height))
