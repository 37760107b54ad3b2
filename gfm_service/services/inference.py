"""The inference engine: resolve the camera and version, decode, :func:`models.predict.predict`, encode.

The service keeps only what is the service's: which camera and version a request means, the
hostile-input rules of decoding (:mod:`gfm_service.services.imaging`) and the encodings of
the response. The maps come from the library's one pipeline, the same function ``gfm
predict`` and ``gfm eval`` call, so the CLI and the service return identical arrays for the
same frame and checkpoint with ``GFM_RUNTIME=torch``. With ONNX Runtime (the CPU default,
:mod:`gfm_service.services.runtimes`) the network forward differs from torch's by about 1e-6
in gamma (tested to 1e-4); the closed forms are the same code. Concurrent requests may share
one forward (:mod:`gfm_service.services.batching`, ``GFM_BATCH_WINDOW_MS``).

Convention:
    Maps are ``(H, W)`` numpy arrays at the output size (the model's input size, or the
    image's with ``output_size=input``): gamma (dimensionless), depth (m, z-depth), height
    above the road (m), valid (bool). Where ``valid`` is False, depth and height are NaN
    (:mod:`models.predict`), so ``height == gamma * depth`` everywhere. A registered camera's
    static mask (its bonnet, a logo) is not ``valid``; inline intrinsics carry none.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gfm_service.errors import BadInput, Forbidden
from gfm_service.schemas.cameras import CameraInputError, Intrinsics, check_image_size
from gfm_service.schemas.inference import (
    EncodedMaps,
    InferencePublic,
    MapName,
    OutputSize,
    Previews,
    Timings,
)
from gfm_service.services.batching import MicroBatcher
from gfm_service.services.cameras import CameraService
from gfm_service.services.encoding import encoded_map, npz_bytes, png_b64
from gfm_service.services.imaging import decode_image
from gfm_service.services.model_cache import ModelCache
from gfm_service.services.registry import ModelRegistry
from models.config import input_size
from models.predict import Prediction, predict
from models.static_mask import StaticMask
from models.visualize import DEPTH_STYLE, GAMMA_STYLE, HEIGHT_STYLE, colourise

__all__ = ["InferenceEngine", "InferenceRequest", "InferenceResult", "InlineCamera", "npz_body", "public", "selected_maps"]


@dataclass(frozen=True)
class InlineCamera:
    """Intrinsics and camera height given with the request instead of a camera id."""

    intrinsics: Intrinsics
    camera_height: float


@dataclass(frozen=True)
class InferenceRequest:
    image: bytes
    camera_id: str | None = None
    inline: InlineCamera | None = None
    version: int | None = None
    outputs: frozenset[MapName] = frozenset(MapName)
    output_size: OutputSize = OutputSize.model
    previews: bool = False
    may_pin_any: bool = True  # False for infer-scope callers: see InferenceEngine.pinned_version


@dataclass(frozen=True)
class InferenceResult:
    version_id: int
    sha256: str
    trained: bool
    camera_id: str | None
    prediction: Prediction
    timings: Timings
    static_mask_applied: bool = False


class InferenceEngine:
    def __init__(self, cameras: CameraService, registry: ModelRegistry, cache: ModelCache,
                 model_width: int | None, model_height: int | None, max_pixels: int,
                 batcher: MicroBatcher | None = None, max_output_pixels: int | None = None) -> None:
        self.cameras = cameras
        self.max_output_pixels = max_output_pixels
        self.registry = registry
        self.cache = cache
        self.model_width = model_width
        self.model_height = model_height
        self.max_pixels = max_pixels
        self.batcher = batcher

    def resolve_camera(self, req: InferenceRequest) -> tuple[Intrinsics, float, StaticMask | None]:
        """The request's intrinsics, camera height and static mask (a registered camera's; none inline)."""
        if (req.camera_id is None) == (req.inline is None):
            raise BadInput("give either camera_id or inline intrinsics + camera_height", code="camera_required")
        if req.camera_id is not None:
            spec = self.cameras.spec(req.camera_id)
            return spec.intrinsics, spec.camera_height, spec.static_mask_region()
        assert req.inline is not None
        return req.inline.intrinsics, req.inline.camera_height, None

    def pinned_version(self, req: InferenceRequest) -> int:
        """The version a request pins, if the caller may use it.

        Admin callers may pin any version. An infer-scope caller may pin only an ``accepted``
        version (the base, imports and gate-accepted adaptations; a production version is
        always accepted) that belongs to no camera or to the request's camera: a rejected
        candidate or another camera's adapted model is refused with 403.
        """
        assert req.version is not None
        v = self.registry.get(req.version)  # 404 if unknown
        if req.may_pin_any:
            return v.id
        if v.status != "accepted":
            raise Forbidden(f"version: model version {v.id} is {v.status}; an infer token may pin only accepted "
                            "versions", code="version_not_servable")
        if v.camera_id is not None and v.camera_id != req.camera_id:
            raise Forbidden(f"version: model version {v.id} was adapted for camera {v.camera_id!r}; an infer token may "
                            "pin only versions of the request's camera or of no camera", code="version_camera_mismatch")
        return v.id

    def check_output_size(self, req: InferenceRequest, intr: Intrinsics) -> None:
        """422 ``output_too_large`` for ``output_size=input`` maps over ``max_output_pixels``
        (their size is the intrinsics', which the image must match)."""
        if req.output_size is not OutputSize.input or self.max_output_pixels is None:
            return
        if intr.width * intr.height > self.max_output_pixels:
            raise BadInput(f"output_size: input-size maps of {intr.width}x{intr.height} exceed this server's "
                           f"{self.max_output_pixels} output pixels (GFM_MAX_OUTPUT_PIXELS); ask output_size=model "
                           "or send a smaller image", code="output_too_large")

    def infer(self, req: InferenceRequest) -> InferenceResult:
        """Run one request. Raises :class:`BadInput`/``NotFound`` before touching the model."""
        t0 = time.perf_counter()
        intr, h_c, static_mask = self.resolve_camera(req)
        self.check_output_size(req, intr)  # before decoding: the bound holds whatever the image claims
        rgb = decode_image(req.image, self.max_pixels)
        h, w = rgb.shape[:2]
        try:  # the one size rule, shared with `gfm predict` / `gfm adapt`
            check_image_size(intr, w, h)
        except CameraInputError as e:
            raise BadInput(e.message, code=e.code) from None
        version_id = self.pinned_version(req) if req.version is not None else self.registry.production_version(req.camera_id)
        loaded = self.cache.get(version_id)  # one resolve per request: hot swap never splits it
        camera = intr.camera(h_c)
        t1 = time.perf_counter()
        size = input_size(loaded.config, self.model_width, self.model_height)
        out_size = camera.size if req.output_size is OutputSize.input else None
        if self.batcher is None:
            pred = predict(loaded.runtime, rgb, camera, input_size=size, output_size=out_size, static_mask=static_mask)
        else:
            pred = self.batcher.predict(loaded.runtime, rgb, camera, size, out_size, static_mask)
        t2 = time.perf_counter()
        ms = lambda a, b: round((b - a) * 1000.0, 3)  # noqa: E731
        return InferenceResult(
            version_id=loaded.version.id,
            sha256=loaded.version.sha256,
            trained=loaded.version.provenance.trained,
            camera_id=req.camera_id,
            prediction=pred,
            static_mask_applied=static_mask is not None,
            timings=Timings(decode_ms=ms(t0, t1), preprocess_ms=pred.timings.preprocess_ms,
                            forward_ms=pred.timings.forward_ms, postprocess_ms=pred.timings.postprocess_ms,
                            total_ms=ms(t0, t2)),
        )


def public(result: InferenceResult, outputs: frozenset[MapName], previews: bool, include_maps: bool) -> InferencePublic:
    """The JSON response for a result (maps as base64 .npy when ``include_maps``)."""
    maps = None
    if include_maps:
        maps = EncodedMaps(**{name.value: encoded_map(arr) for name, arr in selected_maps(result, outputs).items()})
    pv = None
    if previews:
        p = result.prediction
        pv = Previews(gamma=png_b64(colourise(p.gamma, GAMMA_STYLE, p.scene)),  # grey on a static mask only
                      depth=png_b64(colourise(p.depth, DEPTH_STYLE, p.valid)),
                      height=png_b64(colourise(p.height, HEIGHT_STYLE, p.valid)))
    return InferencePublic(
        model_version=result.version_id,
        model_sha256=result.sha256,
        model_trained=result.trained,
        camera_id=result.camera_id,
        normal=[float(v) for v in result.prediction.normal],
        camera_height=result.prediction.camera_height,
        static_mask_applied=result.static_mask_applied,
        intrinsics=Intrinsics.from_camera(result.prediction.camera),
        width=result.prediction.camera.width,
        height=result.prediction.camera.height,
        maps=maps,
        previews=pv,
        timings=result.timings,
    )


def selected_maps(result: InferenceResult, outputs: frozenset[MapName]) -> dict[MapName, np.ndarray]:
    """The requested maps, in a fixed order."""
    return {name: getattr(result.prediction, name.value) for name in MapName if name in outputs}


def npz_body(result: InferenceResult, outputs: frozenset[MapName]) -> bytes:
    """The requested maps as one ``.npz`` archive (``np.load(io.BytesIO(body))[name]``)."""
    return npz_bytes({name.value: arr for name, arr in selected_maps(result, outputs).items()})
