"""Clips: validate an upload completely (:meth:`ClipService.prepare`, no writes), then store its
frames as blobs and one row.

Validation order (nothing is written until all pass): camera exists, container readable
and safe (streamed with running totals), frame count within limits, every frame's header
names the camera's stated image size and the clip's total pixels stay within
``max_clip_pixels`` (all checked *before* any frame is decoded), every frame decodes, poses
(if any) are well formed, and the motion gate finds moving triplets (``adaptation.triplets``).
An upload that also starts a job is checked for the job too before anything is stored
(:meth:`gfm_service.services.jobs.JobService.submit_with_clip`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from adaptation.triplets import MotionConfig, StaticClipError, require_motion
from gfm_service.errors import BadInput, Conflict, NotFound, PayloadTooLarge
from gfm_service.schemas.clips import ClipPublic
from gfm_service.services.archives import load_json, parse_poses, read_container
from gfm_service.services.cameras import CameraService
from gfm_service.services.imaging import decode_image, image_header
from gfm_service.settings import Settings
from gfm_service.store import DataStore, loads, sha256_hex
from gfm_service.store.db import Connection, Row
from gfm_service.store.repositories import ClipRepository
from models.static_mask import StaticMask

__all__ = ["ClipService", "DecodedFrames", "PreparedClip", "motion_config", "check_frames", "check_headers"]


def motion_config(settings: Settings) -> MotionConfig:
    return MotionConfig(min_motion=settings.min_motion, min_translation_m=settings.min_translation_m)


@dataclass(frozen=True)
class PreparedClip:
    """A clip validated completely and not yet stored: an upload (``data``: its frames' bytes,
    stored with the row) or a stream snapshot (frames already stored, ``data`` empty)."""

    camera_id: str
    sha256: str
    size: int
    width: int
    height: int
    frames: list[str]  # the frame blobs' digests, in order
    moving_triplets: int
    poses: np.ndarray | None
    timestamps: list[float | None] | None
    data: tuple[bytes, ...] = ()


@dataclass(frozen=True)
class DecodedFrames:
    """Frames ``(H, W, 3)`` uint8 RGB of one camera, with optional ``(N, 4, 4)`` poses."""

    frames: list[np.ndarray]
    poses: np.ndarray | None


def check_headers(frames: list[bytes], width: int, height: int, settings: Settings) -> None:
    """Frame count, each frame's size (from its header) and the clip's total pixels, all
    before any frame is decoded (a zip of small PNGs can declare gigapixels)."""
    if len(frames) > settings.max_clip_frames:
        raise PayloadTooLarge(f"clip: {len(frames)} frames exceed the limit of {settings.max_clip_frames}",
                              code="too_many_frames")
    total = 0
    for i, data in enumerate(frames):
        _, w, h = image_header(data, settings.max_image_pixels, name=f"frame {i}")
        if (w, h) != (width, height):
            raise BadInput(f"frame {i}: {w}x{h} but the camera's intrinsics are stated for {width}x{height}",
                           code="intrinsics_size_mismatch")
        total += w * h
        if total > settings.max_clip_pixels:
            raise PayloadTooLarge(f"clip: more than {settings.max_clip_pixels} pixels in total (frames x width x "
                                  "height)", code="clip_too_large")


def check_frames(frames: list[np.ndarray], poses: np.ndarray | None, width: int, height: int,
                 settings: Settings, static_mask: StaticMask | None = None) -> int:
    """Size, length and motion checks shared by clips and stream jobs (motion off the camera's
    ``static_mask``); returns moving triplets."""
    if len(frames) < settings.min_clip_frames:
        raise BadInput(f"clip: {len(frames)} frames, at least {settings.min_clip_frames} needed", code="clip_too_short")
    for i, f in enumerate(frames):
        if f.shape[:2] != (height, width):
            raise BadInput(
                f"frame {i}: {f.shape[1]}x{f.shape[0]} but the camera's intrinsics are stated for {width}x{height}",
                code="intrinsics_size_mismatch",
            )
    try:
        return len(require_motion(frames, poses, motion_config(settings), min_targets=1,  # over the keyframes
                                  static_mask=static_mask))
    except StaticClipError as e:
        raise BadInput(str(e), code="static_clip") from e


class ClipService:
    def __init__(self, store: DataStore, cameras: CameraService, settings: Settings) -> None:
        self.store = store
        self.cameras = cameras
        self.settings = settings
        self.repo = ClipRepository(store.db)

    def create(self, camera_id: str, data: bytes, poses_json: str | None) -> ClipPublic:
        """Validate and store an upload."""
        clip = self.prepare(camera_id, data, poses_json)
        self.put_frames(clip)
        with self.store.db.transaction() as conn:
            clip_id = self.insert(conn, clip)
        return self.get(clip_id)

    def prepare(self, camera_id: str, data: bytes, poses_json: str | None) -> PreparedClip:
        """An upload, validated completely (module docstring); nothing is written."""
        spec = self.cameras.spec(camera_id)
        w, h = spec.intrinsics.width, spec.intrinsics.height
        container = read_container(data, self.settings.max_clip_frames, 4 * self.settings.max_upload_bytes,
                                   max_pixels=self.settings.max_image_pixels)
        check_headers(container.frames, w, h, self.settings)
        images = [decode_image(b, self.settings.max_image_pixels, name=f"frame {i}", expect_size=(w, h))
                  for i, b in enumerate(container.frames)]
        raw_poses = container.poses
        if poses_json is not None:
            raw_poses = load_json(poses_json, "poses")
        poses = None if raw_poses is None else parse_poses(raw_poses, len(images))
        moving = check_frames(images, poses, w, h, self.settings, spec.static_mask_region())
        return PreparedClip(camera_id=camera_id, sha256=sha256_hex(data), size=len(data), width=w, height=h,
                            frames=[sha256_hex(b) for b in container.frames], moving_triplets=moving, poses=poses,
                            timestamps=None, data=tuple(container.frames))

    def put_frames(self, clip: PreparedClip) -> None:
        """Store an upload's frame blobs (:meth:`~gfm_service.store.DataStore.put_blobs`), before
        the transaction that inserts the clip."""
        self.store.put_blobs(clip.data)

    def insert(self, conn: Connection, clip: PreparedClip) -> int:
        """The clip's row and its blob references, in the caller's transaction (its frames
        stored before: :meth:`put_frames`); returns its id."""
        return self.repo.insert(conn, clip.camera_id, sha256=clip.sha256, size=clip.size,
                                moving_triplets=clip.moving_triplets, width=clip.width, height=clip.height,
                                frames=clip.frames, poses=None if clip.poses is None else clip.poses.tolist(),
                                timestamps=clip.timestamps, created=time.time())

    def _row(self, clip_id: int) -> Row:
        row = self.repo.get(clip_id)
        if row is None:
            raise NotFound(f"clip {clip_id} does not exist", code="clip_not_found")
        return row

    def get(self, clip_id: int) -> ClipPublic:
        return self._public(self._row(clip_id))

    def list(self, camera_id: str | None = None) -> list[ClipPublic]:
        return [self._public(r) for r in self.repo.list(camera_id)]

    def delete(self, clip_id: int) -> None:
        """Delete a clip that no queued or running job and no kept (not rejected) version needs:
        409 ``clip_in_use`` naming them otherwise. Its frames' blobs go with the next sweep after
        the grace period, unless another clip or stream frame uses them."""
        with self.store.db.transaction() as conn:
            jobs, versions = self.repo.needed(conn).get(clip_id, ([], []))
            if jobs or versions:
                raise Conflict(f"clip {clip_id} is still needed: jobs {jobs}, versions {versions} (delete or reject "
                               "those versions, or wait for the jobs, first)", code="clip_in_use")
            if not self.repo.delete(conn, clip_id, time.time()):
                raise NotFound(f"clip {clip_id} does not exist", code="clip_not_found")

    @staticmethod
    def _public(row: Row) -> ClipPublic:
        return ClipPublic(
            id=row["id"], camera_id=row["camera_id"], sha256=row["sha256"], size=row["size"],
            n_frames=row["n_frames"], width=row["width"], height=row["height"],
            has_poses=row["poses"] is not None, moving_triplets=row["moving_triplets"], created=row["created"],
        )

    def camera_of(self, clip_id: int) -> str:
        return str(self._row(clip_id)["camera_id"])

    def frames(self, clip_id: int, indices: Sequence[int]) -> list[np.ndarray]:
        """Decode only the frames ``indices`` of a stored clip (404 ``clip_not_found`` when it is
        gone, 422 ``frame_out_of_range`` when an index is outside it)."""
        shas = loads(self._row(clip_id)["frames"])
        if any(not 0 <= i < len(shas) for i in indices):
            raise BadInput(f"clip {clip_id} has {len(shas)} frames; asked for {list(indices)}", code="frame_out_of_range")
        return [decode_image(self.store.blobs.get(shas[i]), self.settings.max_image_pixels) for i in indices]

    def load(self, clip_id: int) -> DecodedFrames:
        """Decode all frames of a stored clip."""
        row = self._row(clip_id)
        frames = [decode_image(self.store.blobs.get(sha), self.settings.max_image_pixels) for sha in loads(row["frames"])]
        poses = loads(row["poses"])
        return DecodedFrames(frames=frames, poses=None if poses is None else np.asarray(poses, dtype=np.float64))
