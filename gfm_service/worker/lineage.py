"""A version's lineage: the version, its parent, the parent's parent, ... as the registry holds them.

A job's gate scores the held-out triplets of the jobs that made its parent
(:mod:`gfm_service.worker.reference`), and its step weight counts the camera's adapted
versions it descends from (:func:`adaptation.adapt.lineage_step_weight`): both walk this.
"""

from __future__ import annotations

from collections.abc import Iterator

from gfm_service.errors import NotFound
from gfm_service.schemas.models import ModelVersionPublic
from gfm_service.services.registry import ModelRegistry

__all__ = ["adapted_ancestors", "lineage"]


def lineage(registry: ModelRegistry, version_id: int | None, limit: int) -> Iterator[ModelVersionPublic]:
    """``version_id`` and its ancestors, newest first, at most ``limit``; the walk ends at the
    root or at a deleted ancestor (a swept candidate)."""
    for _ in range(limit):
        if version_id is None:
            return
        try:
            version = registry.get(version_id)
        except NotFound:
            return
        yield version
        version_id = version.parent_id


def adapted_ancestors(registry: ModelRegistry, version_id: int, camera_id: str, limit: int) -> int:
    """How many of the ``limit`` newest versions of ``version_id``'s lineage (itself included)
    are adaptations for ``camera_id`` (another camera's, an import or a base count nothing)."""
    return sum(v.source == "adaptation" and v.camera_id == camera_id for v in lineage(registry, version_id, limit))
