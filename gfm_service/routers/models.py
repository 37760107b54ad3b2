"""The model registry: versions, weights download (ETag = sha256), weight import."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, Header, Path, Query, Response, UploadFile
from fastapi.responses import FileResponse

from gfm_service.deps import CallerDep, HeldoutDep, RegistryDep, SettingsDep, require_admin, require_infer, require_read
from gfm_service.schemas.common import ERROR_RESPONSES, MAX_ID, ListPublic
from gfm_service.schemas.heldout import HeldoutPublic
from gfm_service.errors import BadInput
from gfm_service.schemas.models import ModelVersionPublic, VersionStatus, WeightsFormat
from gfm_service.services.uploads import read_limited

VersionId = Annotated[int, Path(ge=1, le=MAX_ID)]

router = APIRouter(prefix="/models", tags=["models"], dependencies=[Depends(require_infer)], responses=ERROR_RESPONSES)


@router.get("", response_model=ListPublic[ModelVersionPublic])
def list_models(registry: RegistryDep, caller: CallerDep, camera_id: Annotated[str | None, Query(max_length=64)] = None,
                status: VersionStatus | None = None) -> ListPublic[ModelVersionPublic]:
    """Versions by id (without the read scope: the accepted ones a token may pin)."""
    data = [v for v in registry.list(camera_id=camera_id, status=status) if caller.sees_version(v.status, v.camera_id)]
    return ListPublic[ModelVersionPublic](data=data, count=len(data))


@router.get("/{version}", response_model=ModelVersionPublic)
def get_model(version: VersionId, registry: RegistryDep, caller: CallerDep) -> ModelVersionPublic:
    v = registry.get(version)
    caller.require_version(v.id, v.status, v.camera_id)
    return v


@router.get("/{version}/weights", response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}}}, 304: {}})
def get_weights(version: VersionId, registry: RegistryDep, caller: CallerDep,
                format: WeightsFormat = "merged",  # noqa: A002 - the query name
                if_none_match: Annotated[str | None, Header()] = None) -> Response:
    """A standalone checkpoint (the default; for an adapter version its base with it merged in,
    ``merged_sha256``), or with ``format=adapter`` an adapter version's own file (``sha256``).
    ETag: the sha256 of the body; If-None-Match -> 304 (after both blobs are checked)."""
    v = registry.get(version)
    caller.require_version(v.id, v.status, v.camera_id)
    if format == "adapter" and v.kind != "adapter":
        raise BadInput(f"format: model version {v.id} is a whole network, not an adapter", code="not_an_adapter")
    stored = format == "adapter" or v.kind == "full"
    digest = v.sha256 if stored else v.merged_sha256
    if if_none_match is not None and digest is not None and if_none_match.strip() in (f'"{digest}"', digest):
        registry.weights_path(v.id)  # a damaged blob is 503, not a 304 for bytes nobody can serve
        if v.base_id is not None and not stored:
            registry.weights_path(v.base_id)
        return Response(status_code=304, headers={"ETag": f'"{digest}"'})
    name = f"gfm-v{v.id}{'-adapter' if format == 'adapter' else ''}.safetensors"
    if stored:
        _, path = registry.weights_path(v.id)
        return FileResponse(path, media_type="application/octet-stream", filename=name,
                            headers={"ETag": f'"{v.sha256}"', "X-GfM-SHA256": v.sha256})
    v, merged = registry.merged_weights(v.id)  # records merged_sha256 the first time
    assert v.merged_sha256 is not None
    return Response(merged, media_type="application/octet-stream",
                    headers={"ETag": f'"{v.merged_sha256}"', "X-GfM-SHA256": v.merged_sha256,
                             "Content-Disposition": f'attachment; filename="{name}"'})


@router.get("/{version}/heldout", response_model=HeldoutPublic, dependencies=[Depends(require_read)])
def get_heldout(version: VersionId, heldout: HeldoutDep) -> HeldoutPublic:
    """Parent and candidate on the held-out frames the gate judged an adapted version on."""
    return heldout.render(version)


@router.delete("/{version}", status_code=204, dependencies=[Depends(require_admin)])
def delete_model(version: VersionId, registry: RegistryDep) -> Response:
    """Delete a version (409 ``version_in_use`` while a production pointer or its history, an adapter
    on it or a job starting from it keeps it); its weights go with the sweep after the grace period."""
    registry.delete(version)
    return Response(status_code=204)


@router.post("", response_model=ModelVersionPublic, status_code=201, dependencies=[Depends(require_admin)])
def import_model(registry: RegistryDep, settings: SettingsDep,
                 weights: Annotated[UploadFile, File(description="safetensors GfM checkpoint, or an adapter file "
                                                               "whose base is a version here")],
                 camera_id: Annotated[str | None, Form(max_length=64)] = None,
                 parent_id: Annotated[int | None, Form(ge=1, le=MAX_ID)] = None,
                 note: Annotated[str | None, Form(max_length=500)] = None) -> ModelVersionPublic:
    data = read_limited(weights, settings.max_weights_bytes, "weights")
    return registry.import_weights(data, camera_id=camera_id, parent_id=parent_id, note=note)
