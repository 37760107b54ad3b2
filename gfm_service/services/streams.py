"""Per-camera rolling frame buffers, snapshots of them as clips, and the online cadence.

The buffer keeps the newest ``stream_buffer_size`` frames of each camera; older rows are
dropped with their blob references in the same transaction. No request deletes a blob: the
sweep (:mod:`gfm_service.services.sweep`) removes a frame's blob once nothing has used it for
the grace period, so a frame that a concurrent post evicts, or that a clip shares, never loses
its bytes under a reader. A stream adaptation job first *snapshots* the buffer into an
immutable clip (so eviction can never pull frames from under a running job) and then runs
like any clip job.
"""

from __future__ import annotations

import time

import numpy as np

from gfm_service.errors import BadInput, NotFound
from gfm_service.schemas.streams import FramePublic
from gfm_service.services.archives import load_json, parse_poses
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService, PreparedClip, check_frames, check_headers
from gfm_service.services.imaging import decode_image
from gfm_service.settings import Settings
from gfm_service.store import DataStore, loads, sha256_hex
from gfm_service.store.db import Connection
from gfm_service.store.repositories import StreamRepository

__all__ = ["StreamService"]


class StreamService:
    def __init__(self, store: DataStore, cameras: CameraService, clips: ClipService, settings: Settings) -> None:
        self.store = store
        self.db = store.db
        self.cameras = cameras
        self.clips = clips
        self.settings = settings
        self.repo = StreamRepository(self.db)

    def append(self, camera_id: str, image: bytes, timestamp: float | None, pose_json: str | None) -> tuple[FramePublic, int]:
        """Validate and buffer one frame; returns it and the buffer length."""
        spec = self.cameras.spec(camera_id)
        rgb = decode_image(image, self.settings.max_image_pixels,
                           expect_size=(spec.intrinsics.width, spec.intrinsics.height))  # size checked before decoding
        pose = None
        if pose_json is not None:
            pose = parse_poses([load_json(pose_json, "pose")], 1)[0].tolist()
        if timestamp is not None and not np.isfinite(timestamp):
            raise BadInput("timestamp: must be finite", code="invalid_timestamp")
        ref = self.store.put_blobs([image])[0]
        created = time.time()
        with self.db.transaction() as conn:
            frame_id = self.repo.append(conn, camera_id, timestamp=timestamp, pose=pose, sha256=ref.sha256,
                                        width=rgb.shape[1], height=rgb.shape[0], created=created)
            self.repo.evict(conn, camera_id, self.settings.stream_buffer_size, created)
            n = self.repo.length(conn, camera_id)
        # built from what was written, not re-read: a concurrent append may already have
        # evicted this frame from a small buffer, and the frame was stored all the same
        frame = FramePublic(id=frame_id, camera_id=camera_id, timestamp=timestamp, has_pose=pose is not None,
                            sha256=ref.sha256, created=created)
        return frame, int(n)

    def frame(self, frame_id: int) -> FramePublic:
        r = self.repo.frame(frame_id)
        if r is None:
            raise NotFound(f"frame {frame_id} is no longer in the buffer", code="frame_not_found")
        return FramePublic(id=r["id"], camera_id=r["camera_id"], timestamp=r["timestamp"], has_pose=r["pose"] is not None,
                           sha256=r["sha256"], created=r["created"])

    def image(self, camera_id: str, frame_id: int) -> tuple[bytes, str]:
        """A buffered frame's stored bytes (PNG or JPEG, as uploaded) and their media type."""
        self.cameras.spec(camera_id)
        frame = self.frame(frame_id)
        if frame.camera_id != camera_id:
            raise NotFound(f"frame {frame_id} is not in camera {camera_id!r}'s buffer", code="frame_not_found")
        data = self.store.blobs.get(frame.sha256)
        return data, "image/png" if data.startswith(b"\x89PNG") else "image/jpeg"

    def list(self, camera_id: str) -> list[FramePublic]:
        self.cameras.spec(camera_id)
        rows = self.repo.frames(camera_id)
        return [FramePublic(id=r["id"], camera_id=r["camera_id"], timestamp=r["timestamp"], has_pose=r["pose"] is not None,
                            sha256=r["sha256"], created=r["created"]) for r in rows]

    def frames_since_snapshot(self, camera_id: str) -> int:
        return self.repo.arrived_since_snapshot(camera_id)

    def prepare_snapshot(self, camera_id: str) -> PreparedClip:
        """The camera's buffer as a clip, validated like an upload; nothing is written (the
        job that uses it stores it: :meth:`store_snapshot`)."""
        spec = self.cameras.spec(camera_id)
        rows = self.repo.frames(camera_id)
        blobs = [self.store.blobs.get(r["sha256"]) for r in rows]
        check_headers(blobs, spec.intrinsics.width, spec.intrinsics.height, self.settings)
        frames = [decode_image(b, self.settings.max_image_pixels) for b in blobs]
        all_posed = bool(rows) and all(r["pose"] is not None for r in rows)
        poses = np.asarray([loads(r["pose"]) for r in rows], dtype=np.float64) if all_posed else None
        w, h = spec.intrinsics.width, spec.intrinsics.height
        moving = check_frames(frames, poses, w, h, self.settings, spec.static_mask_region())
        digests = [r["sha256"] for r in rows]
        return PreparedClip(camera_id=camera_id, sha256=sha256_hex("".join(digests).encode()), size=0, width=w,
                            height=h, frames=digests, moving_triplets=moving, poses=poses,
                            timestamps=[r["timestamp"] for r in rows])

    def store_snapshot(self, conn: Connection, clip: PreparedClip) -> int:
        """Freeze a prepared snapshot as a clip (its frames' blobs stay referenced by it, however
        the buffer evicts) and zero the camera's arrivals, in the caller's transaction; returns its id."""
        clip_id = self.clips.insert(conn, clip)
        self.repo.reset_arrivals(conn, clip.camera_id)
        return clip_id
