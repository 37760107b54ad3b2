"""Requests that span services: a clip upload that may start a job, a stream frame that may
be inferred and may trigger online adaptation, and parsing the inference form."""

from __future__ import annotations

from gfm_service.errors import BadInput
from gfm_service.schemas.cameras import CameraInputError, inline_camera
from gfm_service.schemas.clips import ClipUploadPublic
from gfm_service.schemas.inference import MapName, OutputSize
from gfm_service.schemas.streams import FrameAppendPublic
from gfm_service.services.clips import ClipService
from gfm_service.services.inference import (
    InferenceEngine,
    InferenceRequest,
    InlineCamera,
    public,
)
from gfm_service.services.jobs import JobService
from gfm_service.services.streams import StreamService

__all__ = ["ingest_clip", "ingest_frame", "parse_outputs", "inference_request"]


def ingest_clip(clips: ClipService, jobs: JobService, camera_id: str, data: bytes, poses_json: str | None,
                adapt: bool, steps: int | None, promote: bool) -> ClipUploadPublic:
    """Store a clip; with ``adapt`` also submit a job on it, the clip stored only with the job
    (a refused job, e.g. ``too_many_steps`` or ``queue_full``, stores nothing)."""
    if not adapt:
        return ClipUploadPublic(clip=clips.create(camera_id, data, poses_json), job_id=None)
    prepared = clips.prepare(camera_id, data, poses_json)
    job = jobs.submit_with_clip(prepared, steps, promote)
    return ClipUploadPublic(clip=clips.get(job.spec.clip_ids[0]), job_id=job.id)


def parse_outputs(text: str | None) -> frozenset[MapName]:
    """``"gamma,depth"`` -> the map set; None or empty -> all maps."""
    if not text:
        return frozenset(MapName)
    names = [t.strip() for t in text.split(",") if t.strip()]
    try:
        return frozenset(MapName(n) for n in names)
    except ValueError:
        raise BadInput(f"outputs: {text!r}: each must be one of {[m.value for m in MapName]}", code="invalid_outputs") from None


def inference_request(image: bytes, camera_id: str | None, fx: float | None, fy: float | None, cx: float | None,
                      cy: float | None, width: int | None, height: int | None, camera_height: float | None,
                      version: int | None, outputs: str | None, output_size: OutputSize, previews: bool,
                      may_pin_any: bool = True) -> InferenceRequest:
    """Build an :class:`InferenceRequest` from form fields (inline intrinsics validated here).

    ``may_pin_any`` (admin callers): ``version`` may name any version; otherwise only an
    accepted one compatible with the camera (checked by the engine).
    """
    inline_fields = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": width, "height": height}
    inline = None
    if any(v is not None for v in [*inline_fields.values(), camera_height]):
        if camera_id is not None:
            raise BadInput("give either camera_id or inline intrinsics, not both", code="camera_ambiguous")
        missing = [k for k, v in {**inline_fields, "camera_height": camera_height}.items() if v is None]
        if missing:
            raise BadInput(f"inline camera: missing {', '.join(missing)}", code="camera_required")
        assert camera_height is not None
        try:  # the one check of inline intrinsics, shared with `gfm predict` / `gfm adapt`
            intr, h_c = inline_camera(camera_height=camera_height, **inline_fields)  # type: ignore[arg-type]
        except CameraInputError as e:
            raise BadInput(e.message, code=e.code) from None
        inline = InlineCamera(intrinsics=intr, camera_height=h_c)
    return InferenceRequest(image=image, camera_id=camera_id, inline=inline, version=version,
                            outputs=parse_outputs(outputs), output_size=output_size, previews=previews,
                            may_pin_any=may_pin_any)


def ingest_frame(streams: StreamService, jobs: JobService, engine: InferenceEngine, camera_id: str, data: bytes,
                 timestamp: float | None, pose_json: str | None, infer: bool) -> FrameAppendPublic:
    """Buffer a frame, optionally infer it, and start online adaptation when it is due."""
    frame, n = streams.append(camera_id, data, timestamp, pose_json)
    inference = None
    if infer:
        req = InferenceRequest(image=data, camera_id=camera_id)
        inference = public(engine.infer(req), req.outputs, previews=False, include_maps=True)
    job_id = jobs.maybe_start_online(camera_id)
    return FrameAppendPublic(frame=frame, buffered=n, job_id=job_id, inference=inference)
