"""Clips: unlabeled footage of one camera (zip/tar of images, or mp4/avi)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, Path, Query, Response, UploadFile

from gfm_service.deps import ClipsDep, JobsDep, SettingsDep, require_admin, require_infer, require_read
from gfm_service.schemas.clips import ClipPublic, ClipUploadPublic
from gfm_service.schemas.common import ERROR_RESPONSES, MAX_ID, MAX_STEPS, ListPublic
from gfm_service.services.ingest import ingest_clip
from gfm_service.services.uploads import read_limited

router = APIRouter(prefix="/clips", tags=["clips"], dependencies=[Depends(require_infer)], responses=ERROR_RESPONSES)


@router.post("", response_model=ClipUploadPublic, status_code=201, dependencies=[Depends(require_admin)])
def post_clip(
    clips: ClipsDep,
    jobs: JobsDep,
    settings: SettingsDep,
    camera_id: Annotated[str, Form(max_length=64)],
    file: Annotated[UploadFile, File(description="zip/tar of ordered images, or mp4/avi")],
    poses: Annotated[str | None, Form(description="JSON list of camera-to-world 4x4, one per frame")] = None,
    adapt: Annotated[bool, Form(description="start an adaptation job on this clip")] = False,
    steps: Annotated[int | None, Form(ge=1, le=MAX_STEPS)] = None,
    promote: Annotated[bool, Form()] = False,
) -> ClipUploadPublic:
    data = read_limited(file, settings.max_upload_bytes, "file")
    return ingest_clip(clips, jobs, camera_id, data, poses, adapt, steps, promote)


@router.get("/{clip_id}", response_model=ClipPublic, dependencies=[Depends(require_read)])
def get_clip(clip_id: Annotated[int, Path(ge=1, le=MAX_ID)], clips: ClipsDep) -> ClipPublic:
    return clips.get(clip_id)


@router.get("", response_model=ListPublic[ClipPublic], dependencies=[Depends(require_admin)])
def list_clips(clips: ClipsDep, camera_id: Annotated[str | None, Query(max_length=64)] = None) -> ListPublic[ClipPublic]:
    data = clips.list(camera_id)
    return ListPublic[ClipPublic](data=data, count=len(data))


@router.delete("/{clip_id}", status_code=204, dependencies=[Depends(require_admin)])
def delete_clip(clip_id: Annotated[int, Path(ge=1, le=MAX_ID)], clips: ClipsDep) -> Response:
    """Delete a clip (409 ``clip_in_use`` while a queued or running job or a kept version needs it)."""
    clips.delete(clip_id)
    return Response(status_code=204)
