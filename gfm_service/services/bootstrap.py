"""Startup duties: register the base model once (re-storing its blob if lost), and recover
jobs whose server is gone (expired leases)."""

from __future__ import annotations

import logging

from gfm_service.schemas.models import ModelVersionPublic
from gfm_service.services.jobs import recover_expired
from gfm_service.services.registry import ModelRegistry, NewVersion
from gfm_service.services.weights import base_weights
from gfm_service.settings import Settings
from gfm_service.store import Database, sha256_hex
from models.checkpoint import read_checkpoint_meta

__all__ = ["ensure_base_version", "mark_interrupted"]

log = logging.getLogger("gfm_service.bootstrap")


def ensure_base_version(registry: ModelRegistry, settings: Settings) -> ModelVersionPublic:
    """The base version for the current base weights (registered on first sight of them).

    The base weights are at hand (shipped or configured), so a base blob that was deleted
    or damaged on disk is simply stored again (same bytes, same sha256) instead of keeping
    the server from starting.
    """
    data, provenance = base_weights(settings)
    digest = sha256_hex(data)
    existing = registry.find_base(digest)
    if existing is not None:
        if not registry.blob_intact(existing.sha256):
            registry.store.blobs.restore(data)
            log.warning("base weights blob was missing or damaged: stored it again",
                        extra={"version": existing.id, "sha256": digest})
        return existing
    config = read_checkpoint_meta(data).config
    version = registry.register(
        data, NewVersion(source="base", status="accepted", config=config, provenance=provenance)
    )
    log.info("registered base model", extra={"version": version.id, "sha256": version.sha256,
                                               "trained": provenance.trained})
    return version


def mark_interrupted(db: Database) -> list[int]:
    """Start-up recovery: running jobs whose lease expired become ``interrupted``.

    Only expired leases: a job another live server runs on the same data dir keeps its
    state, and queued jobs stay queued for any runner (:func:`jobs.recover_expired`).
    """
    return recover_expired(db)
