"""Micro-batching of concurrent inference requests into one :func:`models.predict.predict_batch`.

Request threads decode their image and resolve their version themselves, then hand the
prediction to one inference thread: it waits up to ``window_ms`` after the first request
for more (at most ``max_batch``), runs each group of requests that share a runtime and
input size as one batched forward, and hands every request its own :class:`Prediction`.
Requests of *different* cameras whose adapter versions share one base
(:class:`models.adapter_runtime.AdapterRuntime`) are one group too: their forward is one
:class:`~models.adapter_runtime.MixedBatchRuntime` pass, each sample through its own adapter.
So the two cores split into the request threads (decode, encode, closed forms of other
requests) and one forward at a time on all intra-op threads, instead of several forwards
fighting over the same cores.

``GFM_BATCH_WINDOW_MS=0`` (the default) turns it off: each request runs its own forward.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np

from models.adapter_runtime import AdapterRuntime, MixedBatchRuntime
from models.camera import PinholeCamera
from models.predict import Prediction, predict_batch
from models.runtime import GfmRuntime
from models.static_mask import StaticMask

__all__ = ["MicroBatcher"]


@dataclass
class _Pending:
    runtime: GfmRuntime
    image: np.ndarray
    camera: PinholeCamera
    input_size: tuple[int, int]
    output_size: tuple[int, int] | None
    static_mask: StaticMask | None
    future: Future[Prediction] = field(default_factory=Future)


def _forward_owner(runtime: GfmRuntime) -> object:
    """What one forward can serve together: an adapter's shared base, else the runtime itself."""
    return runtime.shared if isinstance(runtime, AdapterRuntime) else runtime


class MicroBatcher:
    """Collects concurrent predictions into batches (thread-safe; one daemon thread).

    Args:
        window_ms: how long the first request of a batch waits for others (ms, > 0).
        max_batch: most requests in one forward.
    """

    def __init__(self, window_ms: float, max_batch: int) -> None:
        self.window_s = window_ms / 1000.0
        self.max_batch = max_batch
        self._queue: queue.SimpleQueue[_Pending] = queue.SimpleQueue()
        self.batches = 0  # forwards run, and requests in them (metrics, benchmarks)
        self.requests = 0
        threading.Thread(target=self._loop, name="gfm-micro-batcher", daemon=True).start()

    def predict(self, runtime: GfmRuntime, image: np.ndarray, camera: PinholeCamera, input_size: tuple[int, int],
                output_size: tuple[int, int] | None, static_mask: StaticMask | None = None) -> Prediction:
        """What ``predict(runtime, image, camera, input_size=..., output_size=..., static_mask=...)``
        returns, batched with whatever arrives in the same window; raises what that call would raise."""
        item = _Pending(runtime, image, camera, input_size, output_size, static_mask)
        self._queue.put(item)
        return item.future.result()

    def _collect(self) -> list[_Pending]:
        batch = [self._queue.get()]
        deadline = time.monotonic() + self.window_s
        while len(batch) < self.max_batch:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                batch.append(self._queue.get(timeout=left))
            except queue.Empty:
                break
        return batch

    def _loop(self) -> None:
        while True:
            batch = self._collect()
            groups: dict[tuple[int, tuple[int, int]], list[_Pending]] = {}
            for item in batch:
                groups.setdefault((id(_forward_owner(item.runtime)), item.input_size), []).append(item)
            for items in groups.values():
                self._run(items)

    def _run(self, items: list[_Pending]) -> None:
        runtime = items[0].runtime
        if any(i.runtime is not runtime for i in items):  # adapters of one shared base
            runtime = MixedBatchRuntime(tuple(i.runtime for i in items))  # type: ignore[arg-type]
        try:
            preds = predict_batch(runtime, [i.image for i in items], [i.camera for i in items],
                                  input_size=items[0].input_size, output_sizes=[i.output_size for i in items],
                                  static_masks=[i.static_mask for i in items])
        except Exception as e:  # noqa: BLE001 - the failing request raises it, the others still get maps
            if len(items) > 1:
                for i in items:
                    self._run([i])
            else:
                items[0].future.set_exception(e)
            return
        self.batches += 1
        self.requests += len(items)
        for i, p in zip(items, preds):
            i.future.set_result(p)
