"""Everything one app instance owns, built from its settings (no import-time globals)."""

from __future__ import annotations

from dataclasses import dataclass

from gfm_service.metrics import ServiceMetrics
from gfm_service.services.batching import MicroBatcher
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService
from gfm_service.services.heldout import HeldoutRenderer
from gfm_service.services.inference import InferenceEngine
from gfm_service.services.jobs import JobService
from gfm_service.services.model_cache import ModelCache
from gfm_service.services.readiness import WriteProbe
from gfm_service.services.registry import ModelRegistry
from gfm_service.services.runtimes import onnx_directory, onnx_exports
from gfm_service.services.storage import StorageService
from gfm_service.services.streams import StreamService
from gfm_service.services.sweep import Sweeper
from gfm_service.settings import Settings
from gfm_service.store import DataStore
from gfm_service.worker.runner import Runner, make_runner

__all__ = ["AppContext", "build_context"]


@dataclass
class AppContext:
    settings: Settings
    store: DataStore
    cameras: CameraService
    registry: ModelRegistry
    cache: ModelCache
    engine: InferenceEngine
    clips: ClipService
    jobs: JobService
    streams: StreamService
    heldout: HeldoutRenderer
    runner: Runner
    sweeper: Sweeper
    storage: StorageService
    write_probe: WriteProbe
    metrics: ServiceMetrics


def build_context(settings: Settings) -> AppContext:
    """Open the data dir and wire the services together (starts neither the runner nor the sweeper)."""
    store = DataStore.from_settings(settings)
    cameras = CameraService(store.db)
    registry = ModelRegistry(store)
    cache = ModelCache(registry, settings.model_cache_size, onnx_exports(settings), (settings.model_width, settings.model_height),
                       adapter_bytes=settings.adapter_cache_bytes)
    batcher = MicroBatcher(settings.batch_window_ms, settings.max_batch) if settings.batch_window_ms > 0 else None
    engine = InferenceEngine(cameras, registry, cache, settings.model_width, settings.model_height,
                             settings.max_image_pixels, batcher, max_output_pixels=settings.max_output_pixels)
    clips = ClipService(store, cameras, settings)
    streams = StreamService(store, cameras, clips, settings)
    jobs = JobService(store.db, cameras, clips, streams, registry, settings)
    heldout = HeldoutRenderer(registry, cache, clips, cameras, settings.model_width, settings.model_height)
    runner = make_runner(store.db, settings)
    sweeper = Sweeper(store, settings, onnx_directory(settings))
    return AppContext(settings=settings, store=store, cameras=cameras, registry=registry, cache=cache,
                      engine=engine, clips=clips, jobs=jobs, streams=streams, heldout=heldout, runner=runner,
                      sweeper=sweeper, storage=StorageService(store, sweeper),
                      write_probe=WriteProbe(store, settings.ready_probe_interval_s), metrics=ServiceMetrics())
