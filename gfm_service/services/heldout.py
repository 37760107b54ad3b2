"""Held-out frames of an adapted version through its parent and through it.

The gate decided on these frames (the job's ``provenance.heldout_frames``: centres of the
held-out triplets, never trained on), so they are the fair before/after pictures of a
candidate. Both models run through the library's one prediction pipeline
(:func:`models.predict.predict`) at the serving input size, with the camera's intrinsics,
height and static mask (as ``POST /v1/infer`` serves them). Versions are immutable, so a
rendering is kept (a few, least recently used) for as long as the camera's record is unchanged.
"""

from __future__ import annotations

import collections
import threading

import numpy as np

from gfm_service.errors import Conflict
from gfm_service.schemas.inference import EncodedMaps
from gfm_service.schemas.heldout import HeldoutFrame, HeldoutPublic
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService
from gfm_service.services.encoding import encoded_map, png_b64
from gfm_service.services.model_cache import ModelCache
from gfm_service.services.registry import ModelRegistry
from models.config import input_size
from models.images import resize_rgb
from models.predict import Prediction, predict

__all__ = ["HeldoutRenderer", "MAX_FRAMES"]

MAX_FRAMES = 4
"""Held-out frames shown per version (the first ones of the gate's set)."""
_KEPT = 8


def _maps(p: Prediction) -> EncodedMaps:
    return EncodedMaps(gamma=encoded_map(p.gamma), depth=encoded_map(p.depth), height=encoded_map(p.height),
                       valid=encoded_map(p.valid))


class HeldoutRenderer:
    def __init__(self, registry: ModelRegistry, cache: ModelCache, clips: ClipService, cameras: CameraService,
                 model_width: int | None, model_height: int | None) -> None:
        self.registry, self.cache, self.clips, self.cameras = registry, cache, clips, cameras
        self.model_width, self.model_height = model_width, model_height
        self._kept: collections.OrderedDict[tuple[int, str], HeldoutPublic] = collections.OrderedDict()
        self._lock = threading.Lock()

    def render(self, version_id: int) -> HeldoutPublic:
        """Parent and candidate on the version's held-out frames (404 unknown version, 409
        for a version without held-out frames: the base, an import, or one adapted before
        they were recorded)."""
        version = self.registry.get(version_id)
        held = version.provenance.heldout_frames
        if version.source != "adaptation" or version.parent_id is None or version.camera_id is None:
            raise Conflict(f"version {version_id} is a {version.source} version; only adapted versions have "
                           "held-out frames", code="no_heldout_frames")
        if not held:
            raise Conflict(f"version {version_id} was adapted before held-out frames were recorded",
                           code="no_heldout_frames")
        spec = self.cameras.spec(version.camera_id)
        key = (version_id, spec.model_dump_json())  # a camera PUT since (a new mask, say) renders again
        with self._lock:
            if key in self._kept:
                self._kept.move_to_end(key)
                return self._kept[key]
        camera, static_mask = spec.intrinsics.camera(spec.camera_height), spec.static_mask_region()
        parent, candidate = self.cache.get(version.parent_id), self.cache.get(version_id)
        size = input_size(candidate.config, self.model_width, self.model_height)
        frames, decoded = [], {}
        for ref in held[:MAX_FRAMES]:
            clip_id, index = ref.clip_id, ref.frame
            if clip_id not in decoded:
                decoded[clip_id] = self.clips.load(clip_id).frames
            rgb = decoded[clip_id][index]
            before, after = (predict(m.runtime, rgb, camera, input_size=size, static_mask=static_mask)
                             for m in (parent, candidate))
            bgr = np.ascontiguousarray(resize_rgb(rgb, *size)[:, :, ::-1])  # PNGs take OpenCV's BGR
            frames.append(HeldoutFrame(clip_id=clip_id, frame=index, parent=_maps(before), candidate=_maps(after),
                                       image_png_b64=png_b64(bgr)))
        out = HeldoutPublic(version_id=version_id, parent_id=version.parent_id, camera_id=version.camera_id,
                            width=size[0], height=size[1], frames=frames)
        with self._lock:
            self._kept[key] = out
            while len(self._kept) > _KEPT:
                self._kept.popitem(last=False)
        return out
