"""The gate's reference triplets for a job: the held-out triplets of the jobs that made its parent.

A job's own held-out triplets come from its new clip alone, so its photometric gain says
nothing about the road production was adapted on before. Every adapted version records its
held-out triplets (frames and the fixed poses the gate used: ``Provenance.heldout_frames``);
a new job walks its parent's lineage back ``Settings.gate_reference_jobs`` versions and gives
the gate up to ``Settings.gate_max_triplets`` of those triplets, spread over the jobs as
:func:`adaptation.gate.reference_batch` spreads them (only those frames are decoded). Clips a kept version needs cannot be deleted, so the
frames are there; a version made before the poses were recorded contributes nothing.
"""

from __future__ import annotations

import logging

import numpy as np

from adaptation.batch import TripletBatch
from adaptation.gate.reference import spread_evenly
from adaptation.triplets import ClipFrames, MotionConfig, PoseMode, SourceConfig, StaticClipError, TripletSource
from gfm_service.errors import ServiceError
from gfm_service.schemas.models import HeldoutRef
from gfm_service.services.clips import ClipService
from gfm_service.services.registry import ModelRegistry
from gfm_service.worker.lineage import lineage
from models.static_mask import StaticMask

__all__ = ["reference_triplets"]

log = logging.getLogger(__name__)

_AS_RECORDED = SourceConfig(pose_mode=PoseMode.given, motion=MotionConfig(min_motion=0.0, min_translation_m=0.0),
                            heldout_fraction=0.0, keyframes=None)
"""Recorded triplets are taken as they are: they passed the motion gate and the pose checks when
their job ran."""


def _triplet_clip(frames: list[np.ndarray], ref: HeldoutRef, K: np.ndarray, camera_height: float,
                  normal_ref: np.ndarray, static_mask: StaticMask | None) -> ClipFrames:
    """One recorded triplet as a 3-frame clip with given camera-to-world poses (the target at the
    origin), so that the one batch builder makes its batch: ``inv(P_s) @ P_t`` is the stored pose."""
    rel = np.asarray(ref.poses, dtype=np.float64)  # (2, 4, 4) target -> [prev, next]
    if rel.shape != (2, 4, 4) or not np.isfinite(rel).all():
        raise ValueError(f"recorded poses: need finite 2x4x4 transforms, got shape {rel.shape}")
    poses = np.stack([np.linalg.inv(rel[0]), np.eye(4), np.linalg.inv(rel[1])])  # LinAlgError: a ValueError
    return ClipFrames(frames=frames, K=K, camera_height=camera_height, normal_ref=normal_ref, poses=poses,
                      name=f"clip {ref.clip_id} frame {ref.frame}", static_mask=static_mask)


def reference_triplets(registry: ModelRegistry, clips: ClipService, parent_version: int, camera_id: str, jobs: int,
                       max_triplets: int, K: np.ndarray, camera_height: float, normal_ref: np.ndarray,
                       size: tuple[int, int], static_mask: StaticMask | None = None) -> TripletBatch | None:
    """Up to ``max_triplets`` recorded held-out triplets of the ``jobs`` newest versions in
    ``parent_version``'s lineage (itself first) that belong to ``camera_id`` (or to no camera), at
    model ``size``; None when there are none. The walk ends at a deleted ancestor.

    The camera's current ``K`` (px, at its clips' size), ``camera_height`` (m), ``normal_ref``
    and ``static_mask`` apply: they are the camera's, as for the job's own triplets.
    """
    recorded: list[list[HeldoutRef]] = []  # per version, newest first
    for version in lineage(registry, parent_version, jobs):
        if version.camera_id in (None, camera_id):  # another camera's frames are not this camera's road
            recorded.append([r for r in version.provenance.heldout_frames or []
                             if r.poses is not None and r.prev is not None and r.next is not None])
    recorded = [refs for refs in recorded[::-1] if refs]  # oldest first
    minis = []
    for job, index in spread_evenly([len(refs) for refs in recorded], max_triplets):  # decode only these
        ref = recorded[job][index]
        try:
            frames = clips.frames(ref.clip_id, [ref.prev, ref.frame, ref.next])
            minis.append(_triplet_clip(frames, ref, K, camera_height, normal_ref, static_mask))
        except (ServiceError, KeyError, ValueError) as e:
            # a clip that is gone, a blob missing or damaged (BlobNotFound, BlobCorrupt), poses an
            # imported checkpoint recorded malformed: that triplet is skipped, the job goes on
            log.warning("reference triplet skipped", extra={"clip": ref.clip_id, "frame": ref.frame, "why": str(e)})
    if not minis:
        return None
    try:
        source = TripletSource(minis, size, _AS_RECORDED)
    except StaticClipError as e:
        log.warning("reference triplets skipped", extra={"why": str(e)})
        return None
    return source.batch(range(len(source)))
