"""Which forward a loaded version serves with: torch, or its ONNX export on ONNX Runtime.

``GFM_RUNTIME=auto`` (the default) serves with ONNX Runtime on CPU the encoders it is
measured faster for (:data:`ONNX_FASTER_ENCODERS`) and with torch the others;
``GFM_RUNTIME=onnx`` uses ONNX Runtime for every version. Each version is exported once per
serving input size to ``<onnx_dir>/<sha256>-<W>x<H>.onnx`` (:func:`models.onnx_runtime.cached_onnx`) in a
background thread, so loading a version never waits for an export: the version serves with
torch until its graph is ready, then with ONNX Runtime (maps within 1e-4 in gamma of torch:
``tests/models/test_onnx_runtime.py``). A file already on disk is used at once: the adaptation
worker exports each candidate before it registers it (:func:`export_for_registration`), so
promoting an adapted version is a hot swap straight onto ONNX Runtime; an earlier run's
export counts too. ``GFM_RUNTIME=torch``, or a CUDA machine, serves with torch only.

Adapter versions follow their base: one more graph per base and size,
``<sha256>-adapters-<W>x<H>.onnx`` (:mod:`models.onnx_adapters`), takes an adapter's values
as inputs and serves every adapter on that base (torch until it is loaded, and for other
sizes); the worker exports it with the first adapter it registers on the base.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import torch

from gfm_service.settings import Settings
from models.config import GfMConfig, input_size
from models.adapter_runtime import AdapterGraph, SharedBase
from models.gfm import GfM
from models.onnx_adapters import OnnxSharedBase, export_shared_onnx, shared_onnx_file_name
from models.onnx_runtime import OnnxRuntime, cached_onnx, onnx_file_name
from models.predict import for_inference
from models.runtime import GfmRuntime

__all__ = ["ONNX_FASTER_ENCODERS", "OnnxExports", "export_encoders", "export_for_registration", "onnx_directory", "onnx_exports",
           "use_onnx"]

log = logging.getLogger("gfm.runtimes")
T = TypeVar("T")

ONNX_FASTER_ENCODERS = frozenset({"effnet-lite0"})
"""Encoders ``auto`` serves on ONNX Runtime: faster there than torch channels-last on this CPU
(docs/BENCHMARKS.md, Speed). Lite-Mono-8M is not: its NHWC linear layers and exact GELU
become transposes and erf chains that ONNX Runtime runs slower than torch."""


def use_onnx(runtime: str) -> bool:
    """ONNX Runtime may serve (``auto`` or ``onnx``) and the machine has no CUDA (torch stays the GPU path)."""
    return runtime != "torch" and not torch.cuda.is_available()


def export_encoders(runtime: str) -> frozenset[str] | None:
    """The encoders ``runtime`` serves on ONNX Runtime (None: all of them)."""
    return None if runtime == "onnx" else ONNX_FASTER_ENCODERS


class OnnxExports:
    """Exported graphs of loaded versions, made one at a time in a background thread.

    Args:
        directory: where the ``.onnx`` files live (the service uses ``<data_dir>/onnx``).
        threads: ONNX Runtime intra-op threads of each session.
        encoders: the encoders to export (None: all); versions of others serve with torch.
    """

    def __init__(self, directory: Path, threads: int | None, encoders: frozenset[str] | None = None) -> None:
        self.directory = directory
        self.threads = threads
        self.encoders = encoders
        self._jobs: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._pending: set[tuple[str, str, tuple[int, int]]] = set()  # (graph kind, sha256, size)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None  # started by the first export_later

    def _loop(self) -> None:
        while True:
            self._jobs.get()()

    def wants(self, config: GfMConfig) -> bool:
        """Whether versions with this config serve on ONNX Runtime."""
        return self.encoders is None or config.encoder in self.encoders

    def ready(self, model: GfM, sha256: str, size: tuple[int, int]) -> GfmRuntime | None:
        """The ONNX runtime of these weights at ``size`` if its file exists (a bad file is deleted)."""
        return self._load(self.directory / onnx_file_name(sha256, *size),
                          lambda path: OnnxRuntime(path, model.config, threads=self.threads))

    def shared_ready(self, base_sha256: str, size: tuple[int, int]) -> AdapterGraph | None:
        """The adapter graph of the base with digest ``base_sha256`` at ``size`` if its file
        exists (:mod:`models.onnx_adapters`; a bad file is deleted)."""
        return self._load(self.directory / shared_onnx_file_name(base_sha256, *size),
                          lambda path: OnnxSharedBase(path, threads=self.threads))

    def _load(self, path: Path, session: Callable[[Path], T]) -> T | None:
        if not path.exists():
            return None
        try:
            return session(path)
        except Exception:  # noqa: BLE001 - a truncated or foreign file: export again
            log.warning("unreadable ONNX export, exporting again", extra={"path": str(path)})
            path.unlink(missing_ok=True)
            return None

    def export_now(self, model: GfM, sha256: str, size: tuple[int, int]) -> GfmRuntime:
        """Export (if not on disk yet, or if the file there is unreadable) and load, in the
        caller's thread."""
        runtime = self.ready(model, sha256, size)  # a bad file is deleted here, so it is exported again
        if runtime is None:
            cached_onnx(model, sha256, *size, self.directory)
            runtime = self.ready(model, sha256, size)
        if runtime is None:
            raise RuntimeError(f"the ONNX export of {sha256} at {size[0]}x{size[1]} is unreadable")
        return runtime

    def export_shared_now(self, shared: SharedBase, base_sha256: str, size: tuple[int, int]) -> AdapterGraph:
        """:meth:`export_now` of a base's adapter graph."""
        graph = self.shared_ready(base_sha256, size)
        if graph is None:
            export_shared_onnx(shared, *size, self.directory / shared_onnx_file_name(base_sha256, *size))
            graph = self.shared_ready(base_sha256, size)
        if graph is None:
            raise RuntimeError(f"the adapter graph of {base_sha256} at {size[0]}x{size[1]} is unreadable")
        return graph

    def export_later(self, model: GfM, sha256: str, size: tuple[int, int],
                     on_ready: Callable[[GfmRuntime], None]) -> None:
        """Export in the background and call ``on_ready`` with the runtime; failures are logged and
        leave the version on torch."""
        self._in_background(("full", sha256, size), lambda: self.export_now(model, sha256, size), on_ready)

    def export_shared_later(self, shared: SharedBase, base_sha256: str, size: tuple[int, int],
                            on_ready: Callable[[AdapterGraph], None]) -> None:
        """:meth:`export_later` of a base's adapter graph: its adapters serve with torch until then."""
        self._in_background(("adapters", base_sha256, size),
                            lambda: self.export_shared_now(shared, base_sha256, size), on_ready)

    def _in_background(self, key: tuple[str, str, tuple[int, int]], make: Callable[[], T],
                       on_ready: Callable[[T], None]) -> None:
        with self._lock:
            if key in self._pending:
                return
            self._pending.add(key)
            if self._thread is None:
                # a daemon thread: a process that exits does not wait for an export in progress
                self._thread = threading.Thread(target=self._loop, name="onnx-export", daemon=True)
                self._thread.start()

        def job() -> None:
            try:
                on_ready(make())
            except Exception:  # noqa: BLE001 - serving continues on torch
                log.exception("ONNX export failed; serving with torch", extra={"sha256": key[1], "graph": key[0]})
            finally:
                with self._lock:
                    self._pending.discard(key)

        self._jobs.put(job)


def onnx_directory(settings: Settings) -> Path:
    """Where this replica's ONNX exports live: ``onnx_dir``, else ``<data_dir>/onnx``."""
    return settings.onnx_dir or settings.data_dir / "onnx"


def onnx_exports(settings: Settings) -> OnnxExports | None:
    """The exports ``settings`` serve with (:func:`onnx_directory`), or None when versions serve
    with torch only."""
    if not use_onnx(settings.runtime):
        return None
    return OnnxExports(onnx_directory(settings), settings.api_torch_threads, export_encoders(settings.runtime))


def export_for_registration(settings: Settings, model: GfM, sha256: str, adapter_graph: bool = False) -> Path | None:
    """Export the weights with digest ``sha256`` (``model``) where the service will look for
    them, before they are registered, so loading them later needs no export; with
    ``adapter_graph``, the adapter graph of that base (:mod:`models.onnx_adapters`) instead,
    for an adapter version on it.

    Returns:
        The ``.onnx`` file, or None when these settings serve this version with torch.
    """
    exports = onnx_exports(settings)
    if exports is None or not exports.wants(model.config):
        return None
    width, height = input_size(model.config, settings.model_width, settings.model_height)
    if not adapter_graph:
        return cached_onnx(model, sha256, width, height, exports.directory)
    path = exports.directory / shared_onnx_file_name(sha256, width, height)
    return path if path.exists() else export_shared_onnx(SharedBase(for_inference(model)), width, height, path)
