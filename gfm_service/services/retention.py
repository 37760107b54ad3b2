"""The retention policy: which rows the background sweep deletes before it sweeps their blobs
(docs/ARCHITECTURE.md, "Retention").

Kept, always: every version that a production pointer or a pointer's history names (a rollback
may return to it), the base of every live adapter version, the starting point of every queued or
running job, every base and imported version (an admin deletes those by hand,
``DELETE /v1/models/{id}``), and every clip that a queued or running job lists or a kept version
that is not rejected names in its lineage.

Deleted, per camera, among the versions adaptation made that nothing above keeps:

- rejected ones older than ``retain_rejected_days``;
- the others (candidates, and accepted versions never promoted) beyond the newest
  ``retain_candidates``.

Then clips (uploads and stream snapshots) older than ``retain_clips_days`` that nothing keeps.
A ``None`` setting keeps that kind forever. Rows go first, each kind in one transaction that
also drops their blob references; the blob sweep takes the bytes after the grace period.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from gfm_service.settings import Settings
from gfm_service.store import DataStore
from gfm_service.store.repositories import ClipRepository, VersionRepository

__all__ = ["RetentionPolicy", "RetentionReport", "apply_retention"]

log = logging.getLogger("gfm_service.retention")

DAY_S = 86400.0


@dataclass(frozen=True)
class RetentionPolicy:
    candidates: int | None  # newest unpromoted, not rejected, adapted versions kept per camera
    rejected_days: float | None
    clips_days: float | None

    @classmethod
    def from_settings(cls, settings: Settings) -> "RetentionPolicy":
        return cls(candidates=settings.retain_candidates, rejected_days=settings.retain_rejected_days,
                   clips_days=settings.retain_clips_days)


@dataclass(frozen=True)
class RetentionReport:
    versions: tuple[int, ...]  # ids deleted
    clips: tuple[int, ...]


def _expired_versions(store: DataStore, policy: RetentionPolicy, now: float) -> list[int]:
    """Delete the versions the policy lets go (module docstring), in one transaction."""
    repo = VersionRepository(store.db)
    with store.db.transaction() as conn:
        kept = repo.kept(conn)
        seen: dict[str | None, int] = {}
        doomed: list[int] = []
        for row in repo.adapted(conn):  # newest first
            version_id = int(row["id"])
            if version_id in kept:
                continue
            if row["status"] == "rejected":
                if policy.rejected_days is not None and row["created"] < now - policy.rejected_days * DAY_S:
                    doomed.append(version_id)
                continue
            seen[row["camera_id"]] = seen.get(row["camera_id"], 0) + 1
            if policy.candidates is not None and seen[row["camera_id"]] > policy.candidates:
                doomed.append(version_id)
        return repo.delete(conn, doomed, now)


def _expired_clips(store: DataStore, policy: RetentionPolicy, now: float) -> list[int]:
    """Delete the clips older than the policy's age that nothing keeps, in one transaction."""
    if policy.clips_days is None:
        return []
    repo = ClipRepository(store.db)
    with store.db.transaction() as conn:
        needed = repo.needed(conn)
        doomed = [c for c in repo.older_than(conn, now - policy.clips_days * DAY_S) if c not in needed]
        return [c for c in doomed if repo.delete(conn, c, now)]


def apply_retention(store: DataStore, policy: RetentionPolicy, now: float | None = None) -> RetentionReport:
    """One pass of the policy (``now``: its clock, default the time); versions before clips, so
    that the clips only deleted versions named can go in the same pass."""
    now = time.time() if now is None else now
    report = RetentionReport(versions=tuple(_expired_versions(store, policy, now)),
                             clips=tuple(_expired_clips(store, policy, now)))
    if report.versions or report.clips:
        log.info("retention", extra={"versions_deleted": list(report.versions), "clips_deleted": list(report.clips)})
    return report
