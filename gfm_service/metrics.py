"""Prometheus metrics, one :class:`CollectorRegistry` per app (no module-level collectors)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

if TYPE_CHECKING:
    from gfm_service.services.model_cache import CacheStats

__all__ = ["ServiceMetrics", "CONTENT_TYPE"]

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

JOB_STATES = ("queued", "running", "succeeded", "rejected", "failed", "cancelled", "interrupted")


class ServiceMetrics:
    """Counters and histograms of one app, plus gauges read from the store at scrape time."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter("gfm_http_requests", "HTTP requests", ["method", "route", "status"], registry=r)
        self.latency = Histogram(
            "gfm_http_request_seconds", "HTTP request latency", ["method", "route"], registry=r,
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0),
        )
        self.inference = Histogram(
            "gfm_inference_seconds", "Inference latency (decode to maps)", registry=r,
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5),
        )
        self.queue_depth = Gauge("gfm_job_queue_depth", "Queued adaptation jobs", registry=r)
        self.jobs = Gauge("gfm_jobs", "Adaptation jobs by state", ["state"], registry=r)
        self.steps_per_s = Gauge("gfm_adaptation_steps_per_second", "Steps/s of running jobs", registry=r)
        self.loaded = Gauge("gfm_loaded_model_versions", "Model versions held by the inference cache", ["kind"], registry=r)
        self.cache_hits = Gauge("gfm_model_cache_hits", "Inference cache hits since start", ["kind"], registry=r)
        self.cache_misses = Gauge("gfm_model_cache_misses", "Inference cache misses (loads) since start", ["kind"],
                                  registry=r)
        self.adapter_bytes = Gauge("gfm_model_cache_adapter_bytes", "Bytes of prepared adapters held", registry=r)
        self.shared_bases = Gauge("gfm_model_cache_shared_bases", "Base networks shared by adapter versions", registry=r)
        self.integrity = Gauge("gfm_weights_integrity_failures", "Weights blobs found missing or failing their sha256"
                               " since start (those versions are not served)", ["reason"], registry=r)

    def render(self, job_counts: Callable[[], dict[str, int]], steps_per_s: Callable[[], float],
               cache_stats: Callable[[], CacheStats]) -> bytes:
        """Refresh the store-backed gauges and return the exposition text."""
        counts = job_counts()
        for state in JOB_STATES:
            self.jobs.labels(state=state).set(counts.get(state, 0))
        self.queue_depth.set(counts.get("queued", 0))
        self.steps_per_s.set(steps_per_s())
        cache = cache_stats()
        for kind in ("full", "adapter"):
            self.loaded.labels(kind=kind).set(cache.loaded.get(kind, 0))
            self.cache_hits.labels(kind=kind).set(cache.hits.get(kind, 0))
            self.cache_misses.labels(kind=kind).set(cache.misses.get(kind, 0))
        self.adapter_bytes.set(cache.adapter_bytes)
        self.shared_bases.set(cache.shared_bases)
        return generate_latest(self.registry)
