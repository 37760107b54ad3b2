"""Storage use (``GET /v1/storage``) and sweep reports (``POST /v1/storage/sweep``)."""

from __future__ import annotations

from pydantic import BaseModel, Field

__all__ = ["BlobUsage", "CameraStoragePublic", "KindUsage", "RetentionPublic", "StoragePublic", "SweepPublic"]


class BlobUsage(BaseModel):
    blobs: int
    bytes: int


class KindUsage(BlobUsage):
    """Rows of one kind and the distinct blobs they use (a blob that two kinds use counts in both)."""

    rows: int


class CameraStoragePublic(BaseModel):
    camera_id: str | None = Field(description="None: base and imported versions of no camera")
    frames: KindUsage
    clips: KindUsage
    versions: KindUsage
    total: BlobUsage = Field(description="distinct blobs of this camera's rows")


class RetentionPublic(BaseModel):
    """The policy in force (gfm_service/services/retention.py; None: kept forever)."""

    candidates: int | None
    rejected_days: float | None
    clips_days: float | None
    blob_grace_s: float
    sweep_interval_s: float


class StoragePublic(BaseModel):
    total: BlobUsage = Field(description="every blob the service stored and has not swept")
    unsized_blobs: int = Field(description="blobs stored before sizes were recorded: counted, not in bytes, until "
                                           "the next sweep records them")
    unreferenced: BlobUsage = Field(description="blobs no row uses: the sweep deletes them after the grace period")
    frames: KindUsage
    clips: KindUsage
    versions: KindUsage
    cameras: list[CameraStoragePublic]
    retention: RetentionPublic


class SweepPublic(BaseModel):
    """One pass: the rows the retention policy deleted, then the blobs the sweep deleted."""

    versions_deleted: list[int]
    clips_deleted: list[int]
    blobs_adopted: int
    blobs_deleted: int
