"""Online adaptation's cadence, and its back-off after rejected stream jobs.

A camera with ``online_adaptation_every = N`` starts a stream job (from its production
version, promoted only if the gate accepts it) every N new frames. Each stream job in a row
that ends rejected or failed doubles that interval, up to ``2**MAX_BACKOFF_DOUBLINGS``
times; an accepted stream job resets it. So a camera whose video cannot improve its model
(the gate keeps saying no) stops spending a worker on it every N frames, and the camera's
status says so.
"""

from __future__ import annotations

from gfm_service.schemas.cameras import OnlineStatus
from gfm_service.store import Database
from gfm_service.store.repositories import JobRepository

__all__ = ["MAX_BACKOFF_DOUBLINGS", "consecutive_rejections", "online_status"]

MAX_BACKOFF_DOUBLINGS = 5
"""At most 32x the configured interval."""

_LOOKBACK = 64


def consecutive_rejections(db: Database, camera_id: str) -> int:
    """Stream jobs of the camera that ended rejected or failed since its last accepted one
    (other jobs, and cancelled or interrupted ones, neither count nor reset)."""
    count = 0
    for state in JobRepository(db).stream_outcomes(camera_id, _LOOKBACK):
        if state == "succeeded":
            break
        count += 1
    return count


def online_status(db: Database, camera_id: str, every: int, frames_since_snapshot: int) -> OnlineStatus:
    """The camera's online cadence as in force now."""
    rejections = consecutive_rejections(db, camera_id) if every > 0 else 0
    effective = every * 2 ** min(rejections, MAX_BACKOFF_DOUBLINGS)
    return OnlineStatus(every=every, effective_every=effective, consecutive_rejections=rejections,
                        frames_since_snapshot=frames_since_snapshot, backed_off=effective > every)
