"""The inference engine: decode -> resize (K scaled) -> GfM forward -> closed forms -> encode.

Convention:
    Maps leave the engine as ``(H, W)`` numpy arrays at the output size: gamma
    (dimensionless), depth (m, z-depth, ``models.geometry.DEFAULT_MAX_DEPTH`` where not
    valid), height above the road (m), valid (bool). Depth and height are computed with
    the closed forms *at the output size* from the (resampled) gamma, the predicted normal
    and the intrinsics at that size, so ``depth == h_c / (gamma - n . r)`` holds exactly
    wherever ``valid``.
"""

from __future__ import annotations

import base64
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from gfm_service.errors import BadInput, Forbidden
from gfm_service.schemas.cameras import Intrinsics
from gfm_service.schemas.inference import (
    EncodedMap,
    EncodedMaps,
    InferencePublic,
    MapName,
    OutputSize,
    Previews,
    Timings,
)
from gfm_service.services.cameras import CameraService
from gfm_service.services.encoding import npy_b64, npz_bytes
from gfm_service.services.imaging import (
    colourise,
    decode_image,
    png_bytes,
    resize_rgb,
    to_tensor,
)
from gfm_service.services.model_cache import ModelCache
from gfm_service.services.registry import ModelRegistry
from models.geometry import depth_from_gamma, height_from_gamma

__all__ = ["InferenceEngine", "InferenceRequest", "InferenceResult", "InlineCamera", "Maps", "npz_body", "public", "selected_maps"]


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
class Maps:
    """Output maps ``(H, W)``; all four are always computed, the request picks what to send."""

    gamma: np.ndarray
    depth: np.ndarray
    height: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class InferenceResult:
    version_id: int
    sha256: str
    trained: bool
    camera_id: str | None
    normal: list[float]
    camera_height: float
    intrinsics: Intrinsics
    maps: Maps
    timings: Timings


class InferenceEngine:
    def __init__(self, cameras: CameraService, registry: ModelRegistry, cache: ModelCache,
                 model_width: int | None, model_height: int | None, max_pixels: int) -> None:
        self.cameras = cameras
        self.registry = registry
        self.cache = cache
        self.model_width = model_width
        self.model_height = model_height
        self.max_pixels = max_pixels

    def resolve_camera(self, req: InferenceRequest) -> tuple[Intrinsics, float]:
        if (req.camera_id is None) == (req.inline is None):
            raise BadInput("give either camera_id or inline intrinsics + camera_height", code="camera_required")
        if req.camera_id is not None:
            spec = self.cameras.spec(req.camera_id)
            return spec.intrinsics, spec.camera_height
        assert req.inline is not None
        return req.inline.intrinsics, req.inline.camera_height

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

    def infer(self, req: InferenceRequest) -> InferenceResult:
        """Run one request. Raises :class:`BadInput`/``NotFound`` before touching the model."""
        t0 = time.perf_counter()
        intr, h_c = self.resolve_camera(req)
        rgb = decode_image(req.image, self.max_pixels)
        h, w = rgb.shape[:2]
        if (intr.width, intr.height) != (w, h):
            raise BadInput(
                f"intrinsics: stated for {intr.width}x{intr.height} but the image is {w}x{h}",
                code="intrinsics_size_mismatch",
            )
        version_id = self.pinned_version(req) if req.version is not None else self.registry.production_version(req.camera_id)
        loaded = self.cache.get(version_id)  # one resolve per request: hot swap never splits it
        t1 = time.perf_counter()

        # the checkpoint's own input size unless the settings override it
        mw = self.model_width or loaded.model.config.width
        mh = self.model_height or loaded.model.config.height
        k_model = intr.scaled(mw, mh)
        x = to_tensor(resize_rgb(rgb, mw, mh))
        t2 = time.perf_counter()
        with torch.inference_mode():
            out = loaded.model(x.contiguous(memory_format=torch.channels_last))
            gamma = out.gamma[0].float()  # (1, 1, Hm, Wm)
            normal = out.normal.float()  # (1, 3)
        t3 = time.perf_counter()

        with torch.inference_mode():
            if req.output_size is OutputSize.input and (w, h) != (mw, mh):
                gamma = F.interpolate(gamma, size=(h, w), mode="bilinear", align_corners=False)
                k_out = intr
            else:
                k_out = k_model
            K = torch.tensor([k_out.matrix()], dtype=torch.float32)
            hc = torch.tensor([h_c], dtype=torch.float32)
            dres = depth_from_gamma(gamma, K, normal, hc)
            height = height_from_gamma(gamma, dres.depth)
        maps = Maps(
            gamma=gamma[0, 0].numpy().astype(np.float32),
            depth=dres.depth[0, 0].numpy().astype(np.float32),
            height=height[0, 0].numpy().astype(np.float32),
            valid=dres.valid[0, 0].numpy().astype(bool),
        )
        t4 = time.perf_counter()
        ms = lambda a, b: round((b - a) * 1000.0, 3)  # noqa: E731
        return InferenceResult(
            version_id=loaded.version.id,
            sha256=loaded.version.sha256,
            trained=bool(loaded.version.provenance.get("trained", True)),
            camera_id=req.camera_id,
            normal=[float(v) for v in normal[0]],
            camera_height=h_c,
            intrinsics=k_out,
            maps=maps,
            timings=Timings(decode_ms=ms(t0, t1), preprocess_ms=ms(t1, t2), forward_ms=ms(t2, t3),
                            postprocess_ms=ms(t3, t4), total_ms=ms(t0, t4)),
        )


def _encoded(arr: np.ndarray) -> EncodedMap:
    return EncodedMap(dtype=str(arr.dtype), shape=list(arr.shape), npy_b64=npy_b64(arr))


def _png_b64(img: np.ndarray) -> str:
    return base64.b64encode(png_bytes(img)).decode("ascii")


def public(result: InferenceResult, outputs: frozenset[MapName], previews: bool, include_maps: bool) -> InferencePublic:
    """The JSON response for a result (maps as base64 .npy when ``include_maps``)."""
    maps = None
    if include_maps:
        maps = EncodedMaps(**{name.value: _encoded(arr) for name, arr in selected_maps(result, outputs).items()})
    pv = None
    if previews:
        m = result.maps
        pv = Previews(gamma=_png_b64(colourise(m.gamma)), depth=_png_b64(colourise(np.log(m.depth), m.valid)),
                      height=_png_b64(colourise(m.height, m.valid)))
    return InferencePublic(
        model_version=result.version_id,
        model_sha256=result.sha256,
        model_trained=result.trained,
        camera_id=result.camera_id,
        normal=result.normal,
        camera_height=result.camera_height,
        intrinsics=result.intrinsics,
        width=int(result.maps.gamma.shape[1]),
        height=int(result.maps.gamma.shape[0]),
        maps=maps,
        previews=pv,
        timings=result.timings,
    )


def selected_maps(result: InferenceResult, outputs: frozenset[MapName]) -> dict[MapName, np.ndarray]:
    """The requested maps, in a fixed order."""
    return {name: getattr(result.maps, name.value) for name in MapName if name in outputs}


def npz_body(result: InferenceResult, outputs: frozenset[MapName]) -> bytes:
    """The requested maps as one ``.npz`` archive (``np.load(io.BytesIO(body))[name]``)."""
    return npz_bytes({name.value: arr for name, arr in selected_maps(result, outputs).items()})
