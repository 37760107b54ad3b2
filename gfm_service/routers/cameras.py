"""Cameras and their production pointers."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response

from gfm_service.deps import CallerDep, CamerasDep, RegistryDep, require_admin, require_infer
from gfm_service.schemas.cameras import CameraCreate, CameraPublic
from gfm_service.schemas.common import ERROR_RESPONSES, ListPublic
from gfm_service.schemas.models import ProductionPublic, ProductionUpdate

router = APIRouter(prefix="/cameras", tags=["cameras"], dependencies=[Depends(require_infer)],
                   responses=ERROR_RESPONSES)

@router.put("/{camera_id}", response_model=CameraPublic, dependencies=[Depends(require_admin)])
def put_camera(camera_id: str, body: CameraCreate, cameras: CamerasDep, response: Response) -> CameraPublic:
    camera, created = cameras.put(camera_id, body)
    response.status_code = 201 if created else 200
    return camera


@router.get("", response_model=ListPublic[CameraPublic])
def list_cameras(cameras: CamerasDep, caller: CallerDep) -> ListPublic[CameraPublic]:
    """Every camera (a camera-bound token: its own)."""
    data = [c for c in cameras.list() if caller.may_use(c.id)]
    return ListPublic[CameraPublic](data=data, count=len(data))


@router.get("/{camera_id}", response_model=CameraPublic)
def get_camera(camera_id: str, cameras: CamerasDep) -> CameraPublic:
    return cameras.get(camera_id)


@router.get("/{camera_id}/production", response_model=ProductionPublic)
def get_production(camera_id: str, cameras: CamerasDep, registry: RegistryDep) -> ProductionPublic:
    cameras.get(camera_id)
    return registry.production(camera_id)


@router.put("/{camera_id}/production", response_model=ProductionPublic, dependencies=[Depends(require_admin)])
def put_production(camera_id: str, body: ProductionUpdate, cameras: CamerasDep, registry: RegistryDep) -> ProductionPublic:
    cameras.get(camera_id)
    if body.rollback:
        return registry.rollback(camera_id)
    assert body.version is not None
    return registry.promote(camera_id, body.version)
