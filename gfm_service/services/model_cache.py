"""Loaded networks keyed by registry version (LRU, thread-safe, immutable once loaded).

A request takes the loaded model for the version it resolved *once*; promotion only moves
the production pointer, so a request in flight keeps its model object and finishes on it.
Weights are checked against the version's sha256 when they are loaded: a damaged or
missing blob is never served (503, ``ModelRegistry.verified_weights``). Each loaded version
carries the runtime inference runs it with (:mod:`gfm_service.services.runtimes`): torch, or
its ONNX export once that is on disk; the switch replaces the cache entry, so a request keeps
the runtime it resolved.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from dataclasses import dataclass


from gfm_service.schemas.models import ModelVersionPublic
from gfm_service.services.registry import ModelRegistry
from gfm_service.services.runtimes import OnnxExports, serving_size
from gfm_service.services.weights import load_weights
from models.gfm import GfM
from models.predict import for_inference
from models.runtime import GfmRuntime, TorchRuntime

__all__ = ["LoadedVersion", "ModelCache"]


@dataclass(frozen=True)
class LoadedVersion:
    """A version's torch model (adaptation, held-out pictures) and the runtime inference uses."""

    version: ModelVersionPublic
    model: GfM
    runtime: GfmRuntime


class ModelCache:
    """Args:
        registry: where versions and their verified weights come from.
        capacity: versions kept loaded (LRU).
        exports: ONNX exports to serve with, or None for torch only.
        size: ``(model_width, model_height)`` overrides of the serving size (None: the checkpoint's).
    """

    def __init__(self, registry: ModelRegistry, capacity: int, exports: OnnxExports | None = None,
                 size: tuple[int | None, int | None] = (None, None)) -> None:
        self.registry = registry
        self.capacity = capacity
        self.exports = exports
        self.size = size
        self._items: OrderedDict[int, LoadedVersion] = OrderedDict()
        self._lock = threading.Lock()
        self._loading: dict[int, threading.Lock] = {}

    def get(self, version_id: int) -> LoadedVersion:
        """The loaded model of ``version_id`` (loads it once, evicts the least recently used)."""
        with self._lock:
            hit = self._items.get(version_id)
            if hit is not None:
                self._items.move_to_end(version_id)
                return hit
            load_lock = self._loading.setdefault(version_id, threading.Lock())
        with load_lock:  # one loader per version; others wait for it
            with self._lock:
                hit = self._items.get(version_id)
            if hit is not None:
                return hit
            version, data = self.registry.verified_weights(version_id)  # sha256 checked: 503 if not
            loaded = load_weights(data)
            for p in loaded.model.parameters():
                p.requires_grad_(False)
            # channels-last: 10-25 % faster on this CPU, gamma within 5e-7 of the
            # reference layout (benchmarks/results/speed.json)
            model = for_inference(loaded.model)
            item = LoadedVersion(version=version, model=model, runtime=self._runtime(version_id, version, model))
            with self._lock:
                self._items[version_id] = item
                self._items.move_to_end(version_id)
                while len(self._items) > self.capacity:
                    self._items.popitem(last=False)
                self._loading.pop(version_id, None)
            return item

    def _runtime(self, version_id: int, version: ModelVersionPublic, model: GfM) -> GfmRuntime:
        """ONNX Runtime if the export is on disk; else torch, and the export starts in the background."""
        if self.exports is None or not self.exports.wants(model.config):
            return TorchRuntime(model)
        size = serving_size(model.config, *self.size)
        ready = self.exports.ready(model, version.sha256, size)
        if ready is not None:
            return ready
        self.exports.export_later(model, version.sha256, size, lambda rt: self._swap_runtime(version_id, rt))
        return TorchRuntime(model)

    def _swap_runtime(self, version_id: int, runtime: GfmRuntime) -> None:
        with self._lock:
            item = self._items.get(version_id)
            if item is not None:
                self._items[version_id] = dataclasses.replace(item, runtime=runtime)

    def loaded_versions(self) -> list[int]:
        with self._lock:
            return list(self._items)
