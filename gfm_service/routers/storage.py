"""Storage use and the sweep (admin): what the data takes per kind and camera, and a pass now."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from gfm_service.deps import StorageDep, require_admin
from gfm_service.schemas.common import ERROR_RESPONSES
from gfm_service.schemas.storage import StoragePublic, SweepPublic

router = APIRouter(prefix="/storage", tags=["storage"], dependencies=[Depends(require_admin)],
                   responses=ERROR_RESPONSES)


@router.get("", response_model=StoragePublic)
def get_storage(storage: StorageDep) -> StoragePublic:
    """Bytes and counts per kind (buffered frames, clips, versions) and per camera, what awaits the
    sweep, and the retention policy in force."""
    return storage.usage()


@router.post("/sweep", response_model=SweepPublic)
def post_sweep(storage: StorageDep) -> SweepPublic:
    """Run the background pass now: the retention policy, then the blob sweep (409 ``sweep_busy``
    while another replica holds its lease)."""
    return storage.sweep_now()
