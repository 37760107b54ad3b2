"""``POST /v1/infer``: one image in, road geometry out."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, UploadFile
from fastapi.responses import Response

from gfm_service.auth import Scope
from gfm_service.deps import CallerDep, EngineDep, SettingsDep, require_infer
from gfm_service.errors import BadInput
from gfm_service.schemas.common import ERROR_RESPONSES, MAX_DIM, MAX_ID
from gfm_service.schemas.inference import META_HEADER, InferencePublic, OutputSize, ResponseFormat
from gfm_service.services.inference import npz_body, public
from gfm_service.services.ingest import inference_request
from gfm_service.services.uploads import read_limited

router = APIRouter(tags=["inference"], dependencies=[Depends(require_infer)], responses=ERROR_RESPONSES)


@router.post("/infer", response_model=InferencePublic,
             responses={200: {"content": {"application/octet-stream": {}},
                              "description": f"JSON, or with format=npz an .npz body and the metadata in {META_HEADER}"}})
def infer(
    engine: EngineDep,
    settings: SettingsDep,
    caller: CallerDep,
    image: Annotated[UploadFile, File(description="PNG or JPEG")],
    camera_id: Annotated[str | None, Form(max_length=64)] = None,
    fx: Annotated[float | None, Form()] = None,
    fy: Annotated[float | None, Form()] = None,
    cx: Annotated[float | None, Form()] = None,
    cy: Annotated[float | None, Form()] = None,
    width: Annotated[int | None, Form(ge=1, le=MAX_DIM, description="image width the inline intrinsics are stated for")] = None,
    height: Annotated[int | None, Form(ge=1, le=MAX_DIM, description="image height the inline intrinsics are stated for")] = None,
    camera_height: Annotated[float | None, Form(description="metres, [0.05, 100]")] = None,
    version: Annotated[int | None, Form(ge=1, le=MAX_ID, description="pin a version (infer tokens: accepted versions "
                                        "compatible with the camera only)")] = None,
    outputs: Annotated[str | None, Form(max_length=64, description="comma list of gamma,depth,height,valid (default all)")] = None,
    output_size: Annotated[OutputSize, Form()] = OutputSize.model,
    format: Annotated[ResponseFormat, Form()] = ResponseFormat.json,
    previews: Annotated[bool, Form()] = False,
) -> Response | InferencePublic:
    caller.require_camera(camera_id)  # a camera-bound token: one of its cameras, not inline intrinsics
    data = read_limited(image, settings.max_upload_bytes, "image")
    req = inference_request(data, camera_id, fx, fy, cx, cy, width, height, camera_height, version, outputs,
                            output_size, previews, may_pin_any=caller.has(Scope.admin))
    result = engine.infer(req)
    if format is ResponseFormat.npz:
        meta = public(result, req.outputs, previews=False, include_maps=False)
        return Response(npz_body(result, req.outputs), media_type="application/octet-stream",
                        headers={META_HEADER: json.dumps(meta.model_dump(mode="json", exclude_none=True))})
    height, width = result.prediction.gamma.shape
    if (req.outputs or req.previews) and width * height > settings.max_json_map_pixels:
        raise BadInput(f"format: {width}x{height} maps are more than a JSON answer carries on this server "
                       f"({settings.max_json_map_pixels} pixels, GFM_MAX_JSON_MAP_PIXELS); ask format=npz, "
                       "or output_size=model", code="json_too_large")
    return public(result, req.outputs, previews=req.previews, include_maps=True)
