"""Loaded networks keyed by registry version (LRU, thread-safe, immutable once loaded).

A request takes the loaded model for the version it resolved *once*; promotion only moves
the production pointer, so a request in flight keeps its model object and finishes on it.
Weights are checked against the version's sha256 when they are loaded: a damaged or
missing blob is never served (503, ``ModelRegistry.verified_weights``).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import torch

from gfm_service.schemas.models import ModelVersionPublic
from gfm_service.services.registry import ModelRegistry
from gfm_service.services.weights import load_weights
from models.predict import for_inference
from models.gfm import GfM

__all__ = ["LoadedVersion", "ModelCache"]


@dataclass(frozen=True)
class LoadedVersion:
    version: ModelVersionPublic
    model: GfM


class ModelCache:
    def __init__(self, registry: ModelRegistry, capacity: int) -> None:
        self.registry = registry
        self.capacity = capacity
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
            item = LoadedVersion(version=version, model=for_inference(loaded.model))
            with self._lock:
                self._items[version_id] = item
                self._items.move_to_end(version_id)
                while len(self._items) > self.capacity:
                    self._items.popitem(last=False)
                self._loading.pop(version_id, None)
            return item

    def loaded_versions(self) -> list[int]:
        with self._lock:
            return list(self._items)
