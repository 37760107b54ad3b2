"""``create_app(settings)``: the FastAPI application, assembled from its routers.

No module-level state: everything lives on ``app.state.ctx`` (:class:`AppContext`), built
in the lifespan from the settings passed in, so tests can build as many apps as they like.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio
import torch
from fastapi import APIRouter, FastAPI

from gfm_service.context import build_context
from gfm_service.errors import install_error_handlers
from gfm_service.middleware import FORM_OVERHEAD, RouteRule, ServiceMiddleware, route_rules
from gfm_service.routers import adaptations, auth, cameras, clips, health, inference, models, storage, streams, ui
from gfm_service.services.bootstrap import ensure_base_version, mark_interrupted
from gfm_service.settings import Settings

__all__ = ["create_app", "API_PREFIX", "BODY_LIMITS"]

API_PREFIX = "/v1"
log = logging.getLogger("gfm_service.app")

BODY_LIMITS = {
    ("POST", f"{API_PREFIX}/infer"): lambda s: s.max_upload_bytes + FORM_OVERHEAD,
    ("POST", f"{API_PREFIX}/cameras/{{camera_id}}/frames"): lambda s: s.max_upload_bytes + FORM_OVERHEAD,
    ("POST", f"{API_PREFIX}/clips"): lambda s: s.max_upload_bytes + FORM_OVERHEAD,
    ("POST", f"{API_PREFIX}/models"): lambda s: s.max_weights_bytes + FORM_OVERHEAD,
}
"""Per-route body limits (bytes, from the settings); every other route: ``max_json_bytes``."""


_RESOURCES = (auth, cameras, streams, inference, clips, adaptations, models, storage)


def _api_router() -> APIRouter:
    api = APIRouter(prefix=API_PREFIX)
    for module in _RESOURCES:
        api.include_router(module.router)
    return api


def _rules() -> list[RouteRule]:
    """Every route as the middleware matches it, in the order the app includes them."""
    rules = route_rules("", health.router.routes)
    for module in _RESOURCES:
        rules += route_rules(API_PREFIX, module.router.routes)
    return rules


def create_app(settings: Settings, start_runner: bool = True) -> FastAPI:
    """Build the app. ``start_runner=False`` keeps jobs queued (unit tests of the queue)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        torch.set_num_threads(settings.api_torch_threads)
        # sync routes (inference) run in anyio's default pool: a few threads keep every CPU
        # busy; 40 (anyio's default) only queue on the GIL and starve the event loop that
        # answers /healthz and reads request headers
        anyio.to_thread.current_default_thread_limiter().total_tokens = max(8, 4 * settings.api_torch_threads)
        ctx = build_context(settings)
        interrupted = mark_interrupted(ctx.store.db)  # only jobs whose lease expired: never a live one
        base = ensure_base_version(ctx.registry, settings)
        ctx.cache.get(base.id)
        app.state.ctx = ctx
        if settings.exposed_without_auth:
            log.warning("listening beyond localhost WITHOUT auth tokens: anyone who can reach the port can write",
                        extra={"host": settings.host})
        log.info("service ready", extra={"data_dir": str(settings.data_dir), "base_version": base.id,
                                          "base_trained": base.provenance.trained,
                                          "interrupted_jobs": interrupted})
        if start_runner:
            ctx.runner.start()
        ctx.sweeper.start()
        try:
            yield
        finally:
            ctx.sweeper.stop()
            ctx.runner.stop()
            ctx.store.db.close()

    app = FastAPI(title="gfm", version="1", summary="Gamma-from-Mono road geometry service", lifespan=lifespan)
    install_error_handlers(app)

    app.add_middleware(ServiceMiddleware, rules=_rules, settings=settings, body_limits=BODY_LIMITS,
                       metrics=lambda: getattr(getattr(app.state, "ctx", None), "metrics", None),
                       infer_route=f"{API_PREFIX}/infer")

    app.include_router(health.router)
    app.include_router(_api_router())
    app.include_router(ui.build_router())
    return app
