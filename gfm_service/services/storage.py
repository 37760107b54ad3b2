"""Storage use per kind and per camera (:class:`StoragePublic`), and a sweep pass on demand."""

from __future__ import annotations

import dataclasses
from collections import defaultdict

from gfm_service.errors import Conflict
from gfm_service.schemas.storage import (
    BlobUsage,
    CameraStoragePublic,
    KindUsage,
    RetentionPublic,
    StoragePublic,
    SweepPublic,
)
from gfm_service.services.sweep import Sweeper
from gfm_service.store import DataStore
from gfm_service.store.repositories import StorageRepository

__all__ = ["StorageService"]


class StorageService:
    def __init__(self, store: DataStore, sweeper: Sweeper) -> None:
        self.repo = StorageRepository(store.db)
        self.sweeper = sweeper  # also holds the policy in force

    def usage(self) -> StoragePublic:
        rows: dict[tuple[str, str | None], int] = {(r["kind"], r["camera_id"]): int(r["n"]) for r in self.repo.rows()}
        blobs = {(r["kind"], r["camera_id"]): (int(r["blobs"]), int(r["bytes"])) for r in self.repo.by_kind_and_camera()}
        kinds = {r["kind"]: (int(r["blobs"]), int(r["bytes"])) for r in self.repo.by_kind()}
        totals = {r["camera_id"]: BlobUsage(blobs=int(r["blobs"]), bytes=int(r["bytes"])) for r in self.repo.by_camera()}
        rows_of_kind: dict[str, int] = defaultdict(int)
        for (kind, _), n in rows.items():
            rows_of_kind[kind] += n

        def usage(n: int, used: tuple[int, int] | None) -> KindUsage:
            blob_count, size = used or (0, 0)
            return KindUsage(rows=n, blobs=blob_count, bytes=size)

        cameras = sorted({cam for _, cam in rows} | {cam for _, cam in blobs}, key=lambda c: (c is not None, c or ""))
        per_camera = [CameraStoragePublic(
            camera_id=cam, frames=usage(rows.get(("frame", cam), 0), blobs.get(("frame", cam))),
            clips=usage(rows.get(("clip", cam), 0), blobs.get(("clip", cam))),
            versions=usage(rows.get(("version", cam), 0), blobs.get(("version", cam))),
            total=totals.get(cam, BlobUsage(blobs=0, bytes=0))) for cam in cameras]
        total, unreferenced = self.repo.totals(), self.repo.unreferenced()
        return StoragePublic(
            total=BlobUsage(blobs=int(total["blobs"]), bytes=int(total["bytes"])), unsized_blobs=int(total["unsized"]),
            unreferenced=BlobUsage(blobs=int(unreferenced["blobs"]), bytes=int(unreferenced["bytes"])),
            frames=usage(rows_of_kind["frame"], kinds.get("frame")),
            clips=usage(rows_of_kind["clip"], kinds.get("clip")),
            versions=usage(rows_of_kind["version"], kinds.get("version")),
            cameras=per_camera,
            retention=RetentionPublic(**dataclasses.asdict(self.sweeper.policy), blob_grace_s=self.sweeper.grace_s,
                                      sweep_interval_s=self.sweeper.interval_s))

    def sweep_now(self) -> SweepPublic:
        """One pass of the background sweep, now (409 ``sweep_busy`` while another replica holds its lease)."""
        done = self.sweeper.run_once()
        if done is None:
            raise Conflict("another replica holds the sweep's lease; try again after its pass", code="sweep_busy")
        return SweepPublic(versions_deleted=list(done.retention.versions), clips_deleted=list(done.retention.clips),
                           blobs_adopted=done.blobs.adopted, blobs_deleted=done.blobs.deleted)
