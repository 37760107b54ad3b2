"""The model registry: versions, weights download (ETag = sha256), weight import."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, Header, Path, Query, Response, UploadFile
from fastapi.responses import FileResponse

from gfm_service.deps import HeldoutDep, RegistryDep, SettingsDep, require_admin, require_infer
from gfm_service.schemas.common import ERROR_RESPONSES, MAX_ID, ListPublic
from gfm_service.schemas.heldout import HeldoutPublic
from gfm_service.schemas.models import ModelVersionPublic, VersionStatus
from gfm_service.services.uploads import read_limited

VersionId = Annotated[int, Path(ge=1, le=MAX_ID)]

router = APIRouter(prefix="/models", tags=["models"], dependencies=[Depends(require_infer)], responses=ERROR_RESPONSES)


@router.get("", response_model=ListPublic[ModelVersionPublic])
def list_models(registry: RegistryDep, camera_id: Annotated[str | None, Query(max_length=64)] = None,
                status: VersionStatus | None = None) -> ListPublic[ModelVersionPublic]:
    data = registry.list(camera_id=camera_id, status=status)
    return ListPublic[ModelVersionPublic](data=data, count=len(data))


@router.get("/{version}", response_model=ModelVersionPublic)
def get_model(version: VersionId, registry: RegistryDep) -> ModelVersionPublic:
    return registry.get(version)


@router.get("/{version}/weights", response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}}}, 304: {}})
def get_weights(version: VersionId, registry: RegistryDep,
                if_none_match: Annotated[str | None, Header()] = None) -> Response:
    v, path = registry.weights_path(version)
    etag = f'"{v.sha256}"'
    if if_none_match is not None and if_none_match.strip() in (etag, v.sha256):
        return Response(status_code=304, headers={"ETag": etag})
    return FileResponse(path, media_type="application/octet-stream", filename=f"gfm-v{v.id}.safetensors",
                        headers={"ETag": etag, "X-GfM-SHA256": v.sha256})


@router.get("/{version}/heldout", response_model=HeldoutPublic)
def get_heldout(version: VersionId, heldout: HeldoutDep) -> HeldoutPublic:
    """Parent and candidate on the held-out frames the gate judged an adapted version on."""
    return heldout.render(version)


@router.post("", response_model=ModelVersionPublic, status_code=201, dependencies=[Depends(require_admin)])
def import_model(registry: RegistryDep, settings: SettingsDep,
                 weights: Annotated[UploadFile, File(description="safetensors GfM checkpoint")],
                 camera_id: Annotated[str | None, Form(max_length=64)] = None,
                 parent_id: Annotated[int | None, Form(ge=1, le=MAX_ID)] = None,
                 note: Annotated[str | None, Form(max_length=500)] = None) -> ModelVersionPublic:
    data = read_limited(weights, settings.max_weights_bytes, "weights")
    return registry.import_weights(data, camera_id=camera_id, parent_id=parent_id, note=note)
