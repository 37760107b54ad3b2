"""Loaded versions keyed by registry version (LRU, thread-safe, immutable once loaded).

A request takes the loaded version it resolved *once*; promotion only moves the production
pointer, so a request in flight keeps its runtime and finishes on it. Weights are checked
against the version's sha256 when they are loaded: a damaged or missing blob is never
served (503, ``ModelRegistry.verified_weights``).

Two kinds of entry:

- A **full** version is a whole network (LRU by count, ``model_cache_size``), served with the
  runtime :mod:`gfm_service.services.runtimes` picks: torch, or its ONNX export once that is
  on disk; the switch replaces the cache entry, so a request keeps the runtime it resolved.
- An **adapter** version (:mod:`models.adapters`) is served on its base's one
  :class:`~models.adapter_runtime.SharedBase` (built once per base, from the base's cached
  network, without copying it): its entry is the adapter's prepared tensors, 0.87 MB for the
  shipped base, kept LRU by bytes (``adapter_cache_bytes``). Loading an adapter re-checks its base's
  blob, so a base whose file went missing or was damaged takes its adapters out of service
  (503 ``weights_missing`` / ``weights_corrupt``) as they load, never a silent fallback.
  Where the base serves on ONNX Runtime, its adapters do too, once: one graph per base and
  serving size takes the adapter's values as inputs (:mod:`models.onnx_adapters`, exported in
  the background when the base's shared network is first built; torch until then, and for
  other input sizes). A batch of different cameras runs once per adapter on that graph.

Hits, misses and bytes held are counted per kind (:meth:`ModelCache.stats`, ``/metrics``).
"""

from __future__ import annotations

import dataclasses
import threading
from collections import Counter, OrderedDict
from dataclasses import dataclass

from gfm_service.errors import ServiceUnavailable
from gfm_service.schemas.models import ModelVersionPublic, VersionKind
from gfm_service.services.registry import ModelRegistry
from gfm_service.services.runtimes import OnnxExports
from models.config import input_size
from gfm_service.services.weights import load_adapter_bytes, load_weights
from models.adapter_runtime import AdapterGraph, AdapterRuntime, SharedBase
from models.config import GfMConfig
from models.gfm import GfM
from models.predict import for_inference
from models.runtime import GfmRuntime, TorchRuntime

__all__ = ["CacheStats", "LoadedVersion", "ModelCache"]


@dataclass(frozen=True)
class LoadedVersion:
    """A version and the runtime inference uses; ``model`` is a full version's torch network
    (None for an adapter, which runs on its base's shared network)."""

    version: ModelVersionPublic
    runtime: GfmRuntime
    model: GfM | None = None

    @property
    def config(self) -> GfMConfig:
        return self.runtime.config


@dataclass(frozen=True)
class CacheStats:
    """Counters of one cache since start, and what it holds now."""

    hits: dict[VersionKind, int]
    misses: dict[VersionKind, int]
    loaded: dict[VersionKind, int]
    adapter_bytes: int
    shared_bases: int


class ModelCache:
    """Args:
        registry: where versions and their verified weights come from.
        capacity: full versions kept loaded (LRU).
        exports: ONNX exports to serve full versions with, or None for torch only.
        size: ``(model_width, model_height)`` overrides of the serving size (None: the checkpoint's).
        adapter_bytes: bytes of prepared adapters kept loaded (LRU).
    """

    def __init__(self, registry: ModelRegistry, capacity: int, exports: OnnxExports | None = None,
                 size: tuple[int | None, int | None] = (None, None), adapter_bytes: int = 1024 * 1024 * 1024) -> None:
        self.registry = registry
        self.capacity = capacity
        self.exports = exports
        self.size = size
        self.adapter_budget = adapter_bytes
        self._items: OrderedDict[int, LoadedVersion] = OrderedDict()
        self._adapters: OrderedDict[int, tuple[LoadedVersion, int]] = OrderedDict()  # id -> (entry, bytes)
        self._adapter_total = 0
        self._shared: OrderedDict[int, SharedBase] = OrderedDict()  # base version id -> its shared network
        self._hits: Counter[VersionKind] = Counter()
        self._misses: Counter[VersionKind] = Counter()
        self._lock = threading.Lock()
        self._loading: dict[int, threading.Lock] = {}

    def get(self, version_id: int) -> LoadedVersion:
        """The loaded version ``version_id`` (loads it once, evicts the least recently used)."""
        hit = self._hit(version_id)
        if hit is not None:
            return hit
        with self._lock:
            load_lock = self._loading.setdefault(version_id, threading.Lock())
        with load_lock:  # one loader per version; others wait for it
            hit = self._hit(version_id, count=False)
            if hit is not None:
                return hit
            version = self.registry.get(version_id)
            try:
                if version.kind == "adapter":
                    return self._load_adapter(version)
                return self._load_full(version)
            finally:
                with self._lock:
                    self._misses[version.kind] += 1
                    self._loading.pop(version_id, None)

    def _hit(self, version_id: int, count: bool = True) -> LoadedVersion | None:
        with self._lock:
            if version_id in self._items:
                self._items.move_to_end(version_id)
                self._hits["full"] += count
                return self._items[version_id]
            if version_id in self._adapters:
                self._adapters.move_to_end(version_id)
                self._hits["adapter"] += count
                return self._adapters[version_id][0]
        return None

    def _load_full(self, version: ModelVersionPublic) -> LoadedVersion:
        _, data = self.registry.verified_weights(version.id)  # sha256 checked: 503 if not
        loaded = load_weights(data)
        for p in loaded.model.parameters():
            p.requires_grad_(False)
        # channels-last: 10-25 % faster on this CPU, gamma within 5e-7 of the
        # reference layout (benchmarks/results/speed.json)
        model = for_inference(loaded.model)
        item = LoadedVersion(version=version, runtime=self._runtime(version, model), model=model)
        with self._lock:
            self._items[version.id] = item
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)
        return item

    def _load_adapter(self, version: ModelVersionPublic) -> LoadedVersion:
        assert version.base_id is not None, "an adapter version names its base"
        self.registry.weights_path(version.base_id)  # the base's blob, re-checked: 503 if missing or damaged
        shared = self._shared_base(version.base_id)
        _, data = self.registry.verified_weights(version.id)
        adapter = load_adapter_bytes(data)
        base = self.registry.get(version.base_id)
        if adapter.base_sha256 != base.sha256:
            raise ServiceUnavailable(f"model version {version.id}: its adapter file names base weights "
                                     f"{adapter.base_sha256[:12]}..., but its base version {base.id} holds "
                                     f"{base.sha256[:12]}...; the version is out of service", code="weights_corrupt")
        prepared = shared.prepare(adapter)
        item = LoadedVersion(version=version, runtime=AdapterRuntime(shared, prepared))
        with self._lock:
            self._adapters[version.id] = (item, prepared.nbytes)
            self._adapter_total += prepared.nbytes
            while self._adapter_total > self.adapter_budget and len(self._adapters) > 1:
                _, (_, nbytes) = self._adapters.popitem(last=False)
                self._adapter_total -= nbytes
        return item

    def _shared_base(self, base_id: int) -> SharedBase:
        with self._lock:
            shared = self._shared.get(base_id)
            if shared is not None:
                self._shared.move_to_end(base_id)
                return shared
        base = self.get(base_id)
        assert base.model is not None, "an adapter's base is a full version"
        shared = SharedBase(base.model)
        with self._lock:
            if base_id in self._shared:  # another request built it meanwhile
                return self._shared[base_id]
            self._shared[base_id] = shared
            while len(self._shared) > self.capacity:
                self._shared.popitem(last=False)
        self._attach_graph(shared, base.version)
        return shared

    def _attach_graph(self, shared: SharedBase, base: ModelVersionPublic) -> None:
        """The base's adapter graph on ONNX Runtime if its export is on disk; else its adapters
        serve with torch and the export starts in the background (set on ``shared`` when ready)."""
        if self.exports is None or not self.exports.wants(shared.config):
            return
        size = input_size(shared.config, *self.size)
        graph = self.exports.shared_ready(base.sha256, size)
        if graph is not None:
            shared.graph = graph
            return

        def attach(ready: AdapterGraph) -> None:
            shared.graph = ready

        self.exports.export_shared_later(shared, base.sha256, size, attach)

    def _runtime(self, version: ModelVersionPublic, model: GfM) -> GfmRuntime:
        """ONNX Runtime if the export is on disk; else torch, and the export starts in the background."""
        if self.exports is None or not self.exports.wants(model.config):
            return TorchRuntime(model)
        size = input_size(model.config, *self.size)
        ready = self.exports.ready(model, version.sha256, size)
        if ready is not None:
            return ready
        self.exports.export_later(model, version.sha256, size, lambda rt: self._swap_runtime(version.id, rt))
        return TorchRuntime(model)

    def _swap_runtime(self, version_id: int, runtime: GfmRuntime) -> None:
        with self._lock:
            item = self._items.get(version_id)
            if item is not None:
                self._items[version_id] = dataclasses.replace(item, runtime=runtime)

    def loaded_versions(self) -> list[int]:
        with self._lock:
            return [*self._items, *self._adapters]

    def stats(self) -> CacheStats:
        with self._lock:
            return CacheStats(hits=dict(self._hits), misses=dict(self._misses),
                              loaded={"full": len(self._items), "adapter": len(self._adapters)},
                              adapter_bytes=self._adapter_total, shared_bases=len(self._shared))
