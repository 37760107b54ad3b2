"""Operations: liveness, readiness, Prometheus metrics.

``/healthz`` runs on the event loop (no thread, no store): it answers in milliseconds
however busy the inference thread pool is. ``/readyz`` and ``/metrics`` touch the store
(``/readyz``'s write probe at most once per ``ready_probe_interval_s``: ``services/readiness.py``),
so they run in threads of their own small pool (:data:`OPS_THREADS`), never queued behind
inference requests in the default pool.
"""

from __future__ import annotations

import anyio
from fastapi import APIRouter, Request, Response
from pydantic import BaseModel

from gfm_service.deps import ContextDep
from gfm_service.metrics import CONTENT_TYPE
from gfm_service.services import jobs as job_states

router = APIRouter(tags=["operations"])

OPS_THREADS = 2


def _limiter(request: Request) -> anyio.CapacityLimiter:
    """The app's own limiter for operations threads (made inside its running event loop)."""
    limiter = getattr(request.app.state, "ops_limiter", None)
    if limiter is None:
        limiter = request.app.state.ops_limiter = anyio.CapacityLimiter(OPS_THREADS)
    return limiter


class Health(BaseModel):
    status: str


class Ready(BaseModel):
    ready: bool
    model_loaded: bool
    store_writable: bool
    default_version: int | None
    default_model_trained: bool | None
    note: str | None
    loaded_versions: list[int]


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    return Health(status="ok")


@router.get("/readyz", response_model=Ready, responses={503: {"model": Ready}})
async def readyz(ctx: ContextDep, request: Request, response: Response) -> Ready:
    return await anyio.to_thread.run_sync(_readyz, ctx, response, limiter=_limiter(request))


def _readyz(ctx, response: Response) -> Ready:  # noqa: ANN001 - AppContext
    writable = ctx.write_probe.writable()
    version, loaded, trained = None, False, None
    try:
        default = ctx.registry.default_version()
        ctx.cache.get(default.id)
        version, loaded, trained = default.id, True, default.provenance.trained
    except Exception:  # noqa: BLE001 - readiness reports, it does not raise
        loaded = False
    ready = loaded and writable
    if not ready:
        response.status_code = 503
    note = "the base model is an UNTRAINED seeded initialisation (no base weights file)" if trained is False else None
    return Ready(ready=ready, model_loaded=loaded, store_writable=writable, default_version=version,
                 default_model_trained=trained, note=note, loaded_versions=ctx.cache.loaded_versions())


@router.get("/metrics", response_class=Response)
async def metrics(ctx: ContextDep, request: Request) -> Response:
    return await anyio.to_thread.run_sync(_metrics, ctx, limiter=_limiter(request))


def _metrics(ctx) -> Response:  # noqa: ANN001 - AppContext
    for reason, n in ctx.registry.integrity_failures.items():
        ctx.metrics.integrity.labels(reason=reason).set(n)
    body = ctx.metrics.render(
        job_counts=lambda: job_states.job_counts(ctx.store.db),
        steps_per_s=lambda: job_states.running_steps_per_s(ctx.store.db),
        cache_stats=ctx.cache.stats,
    )
    return Response(body, media_type=CONTENT_TYPE)
