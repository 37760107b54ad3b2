"""Streams: frames posted one by one into a camera's rolling buffer."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, Path, Response, UploadFile

from gfm_service.deps import EngineDep, JobsDep, SettingsDep, StreamsDep, require_frames, require_infer, require_ingest
from gfm_service.schemas.common import ERROR_RESPONSES, MAX_ID, MAX_TIMESTAMP, FiniteFloat
from gfm_service.schemas.streams import FrameAppendPublic, FrameListPublic
from gfm_service.services.ingest import ingest_frame
from gfm_service.services.uploads import read_limited

router = APIRouter(prefix="/cameras", tags=["streams"], dependencies=[Depends(require_infer)], responses=ERROR_RESPONSES)


@router.post("/{camera_id}/frames", response_model=FrameAppendPublic, status_code=201,
             dependencies=[Depends(require_ingest)])
def post_frame(
    camera_id: str,
    streams: StreamsDep,
    jobs: JobsDep,
    engine: EngineDep,
    settings: SettingsDep,
    image: Annotated[UploadFile, File(description="PNG or JPEG at the camera's stated size")],
    timestamp: Annotated[FiniteFloat | None, Form(ge=-MAX_TIMESTAMP, le=MAX_TIMESTAMP, description="seconds")] = None,
    pose: Annotated[str | None, Form(max_length=4096, description="camera-to-world 4x4 as JSON")] = None,
    infer: Annotated[bool, Form(description="also run inference on the frame")] = False,
) -> FrameAppendPublic:
    data = read_limited(image, settings.max_upload_bytes, "image")
    return ingest_frame(streams, jobs, engine, camera_id, data, timestamp, pose, infer)


@router.get("/{camera_id}/frames", response_model=FrameListPublic, dependencies=[Depends(require_frames)])
def list_frames(camera_id: str, streams: StreamsDep, settings: SettingsDep) -> FrameListPublic:
    data = streams.list(camera_id)
    return FrameListPublic(data=data, count=len(data), capacity=settings.stream_buffer_size)


@router.get("/{camera_id}/frames/{frame_id}/image", response_class=Response, dependencies=[Depends(require_frames)],
            responses={200: {"content": {"image/png": {}, "image/jpeg": {}}}})
def get_frame_image(camera_id: str, frame_id: Annotated[int, Path(ge=1, le=MAX_ID)], streams: StreamsDep) -> Response:
    """A buffered frame as it was posted (404 once the buffer has evicted it)."""
    data, media_type = streams.image(camera_id, frame_id)
    return Response(data, media_type=media_type, headers={"Cache-Control": "private, max-age=3600"})
