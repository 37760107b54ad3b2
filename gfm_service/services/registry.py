"""The model registry: immutable versions in the blob store, per-camera production pointers.

A version is ``full`` (a whole checkpoint) or an ``adapter`` (:mod:`models.adapters`: a
0.9 MB file of the parameters adaptation trains, on the full version ``base_id``, whose
sha256 the file names). Everything else (status, gate, lineage, pointers) is the same for
both; :meth:`ModelRegistry.merged_weights` rebuilds an adapter version's whole checkpoint.

Version numbers come from the database's auto-numbered key (SQLite ``AUTOINCREMENT``,
PostgreSQL identity) inside the registering transaction, so they only go up and are never
reused. Weights blobs are written (atomically) before the row, so a row always points at a
complete blob. Deletes are soft (``deleted`` flag; the row stays for lineage) and refused while
something keeps the version (:class:`~gfm_service.store.repositories.VersionUsers`); the weights
go with the sweep after the grace period unless another version uses the same bytes.
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from gfm_service.errors import BadInput, Conflict, NotFound, ServiceUnavailable
from gfm_service.schemas.models import ModelVersionPublic, ProductionEvent, ProductionPublic, VersionStatus
from gfm_service.services.weights import (
    check_adapter_fits,
    is_adapter_bytes,
    load_adapter_bytes,
    load_weights_bytes,
    merged_checkpoint,
    provenance_of,
)
from gfm_service.store import BlobCorrupt, BlobNotFound, DataStore, loads, sha256_hex
from gfm_service.store.repositories import CameraRepository, NewVersion, VersionRepository

T = TypeVar("T")
log = logging.getLogger("gfm_service.registry")

__all__ = ["ModelRegistry", "NewVersion"]


class ModelRegistry:
    def __init__(self, store: DataStore) -> None:
        self.store = store
        self.db = store.db
        self.repo = VersionRepository(self.db)
        self.camera_repo = CameraRepository(self.db)
        self.integrity_failures: collections.Counter[str] = collections.Counter()  # reason -> count (metrics)

    # --- versions -------------------------------------------------------------------
    def register(self, weights: bytes, meta: NewVersion) -> ModelVersionPublic:
        """Store the weights blob, then allocate the next version id and insert the row."""
        ref = self.store.put_blobs([weights])[0]
        with self.db.transaction() as conn:
            version_id = self.repo.insert(conn, ref.sha256, ref.size, meta)
        return self.get(version_id)

    def import_weights(self, data: bytes, camera_id: str | None, parent_id: int | None,
                       note: str | None) -> ModelVersionPublic:
        """Validate uploaded checkpoint or adapter bytes and register them as an accepted version.

        Nothing is written unless the camera and parent exist and the weights load; an adapter
        also needs its base (a full version with the sha256 its header names: 409
        ``base_not_found`` otherwise) and must fit it.
        """
        if camera_id is not None and not self.camera_repo.exists(camera_id):
            raise NotFound(f"camera {camera_id!r} does not exist", code="camera_not_found")
        if parent_id is not None:
            self.get(parent_id)
        if is_adapter_bytes(data):
            base = self.full_version(load_adapter_bytes(data).base_sha256)
            _, base_bytes = self.verified_weights(base.id)
            adapter = check_adapter_fits(data, base_bytes)  # 422 unless it fits the base
            provenance = provenance_of(adapter.provenance, source="import", note=note)
            return self.register(data, NewVersion(source="import", status="accepted", config=adapter.config.to_dict(),
                                                  provenance=provenance, parent_id=parent_id or base.id,
                                                  camera_id=camera_id, kind="adapter", base_id=base.id))
        loaded = load_weights_bytes(data)
        provenance = provenance_of(loaded.provenance, source="import", note=note)
        return self.register(data, NewVersion(source="import", status="accepted", config=loaded.config,
                                              provenance=provenance, parent_id=parent_id, camera_id=camera_id))

    def set_status(self, version_id: int, status: VersionStatus) -> ModelVersionPublic:
        """The one change a version allows: a ``candidate`` becomes ``accepted`` or ``rejected``."""
        with self.db.transaction() as conn:
            if not self.repo.set_status(conn, version_id, status):
                raise Conflict(f"model version {version_id} is not a candidate", code="version_not_candidate")
        return self.get(version_id)

    def get(self, version_id: int) -> ModelVersionPublic:
        row = self.repo.get(version_id)
        if row is None:
            raise NotFound(f"model version {version_id} does not exist", code="version_not_found")
        return _public(row)

    def delete(self, version_id: int) -> None:
        """Delete a version nothing keeps: 409 ``version_in_use`` naming what does (a production
        pointer or its history, adapters on it, jobs starting from it; the newest base is the
        default of every camera without a pointer), 404 when there is none."""
        with self.db.transaction() as conn:
            if self.repo.get(version_id, conn) is None:
                raise NotFound(f"model version {version_id} does not exist", code="version_not_found")
            users = self.repo.kept(conn).get(version_id)
            newest = self.repo.newest_base(conn)
            if users or (newest is not None and int(newest["id"]) == version_id):
                why = users.describe() if users else "the default version of every camera without a pointer"
                raise Conflict(f"model version {version_id} is still needed: {why}", code="version_in_use")
            self.repo.delete(conn, [version_id], time.time())

    def list(self, camera_id: str | None = None, status: VersionStatus | None = None) -> list[ModelVersionPublic]:
        return [_public(r) for r in self.repo.list(camera_id, status)]

    def full_version(self, sha256: str) -> ModelVersionPublic:
        """The whole-network version whose weights hash to ``sha256`` (an adapter's base).

        Raises:
            Conflict: none is registered (``base_not_found``).
        """
        row = self.repo.find_full(sha256)
        if row is None:
            raise Conflict(f"the adapter's base (weights sha256 {sha256}) is not a version of this registry: import "
                           "the base checkpoint first", code="base_not_found")
        return _public(row)

    def merged_weights(self, version_id: int) -> tuple[ModelVersionPublic, bytes]:
        """A standalone checkpoint of the version: its stored bytes for a full version; for an
        adapter, its base's weights with the adapter's in place (float32, with the adapter
        version's provenance; the same bytes on every call). Both blobs are sha256-checked; the
        first build records the checkpoint's sha256 (``merged_sha256``), every later one must
        match it. Returns the version as recorded after that.

        Raises:
            ServiceUnavailable: the version's or its base's blob is missing or damaged, or a
                build that differs from the recorded digest (``weights_corrupt``).
        """
        v, data = self.verified_weights(version_id)
        if v.kind == "full":
            return v, data
        assert v.base_id is not None, "an adapter version names its base"
        _, base_bytes = self.verified_weights(v.base_id)
        merged = merged_checkpoint(base_bytes, data, v.provenance)
        digest = sha256_hex(merged)
        if v.merged_sha256 is None:
            with self.db.transaction() as conn:
                self.repo.record_merged_sha256(conn, v.id, digest)
            v = self.get(v.id)
        if v.merged_sha256 != digest:
            self.integrity_failures["corrupt"] += 1
            raise ServiceUnavailable(f"model version {v.id}: its merged checkpoint does not hash to the recorded "
                                     "merged_sha256; the version is out of service", code="weights_corrupt")
        return v, merged

    def find_base(self, sha256: str) -> ModelVersionPublic | None:
        row = self.repo.find_base(sha256)
        return None if row is None else _public(row)

    def default_version(self) -> ModelVersionPublic:
        """The newest base version: what a camera without a production pointer uses."""
        row = self.repo.newest_base()
        if row is None:
            raise NotFound("no base model is registered", code="no_base_model")
        return _public(row)

    def weights_path(self, version_id: int) -> tuple[ModelVersionPublic, Path]:
        """The version and its weights file, checked against the version's sha256 (hashed
        once per file identity, so a blob changed on disk is caught on its next use).

        Raises:
            ServiceUnavailable: ``weights_missing`` / ``weights_corrupt``; that version is out
                of service until its blob is restored (re-import the same file).
        """
        v = self.get(version_id)
        return v, self._checked(v, lambda: self.store.blobs.verified_path(v.sha256))

    def verified_weights(self, version_id: int) -> tuple[ModelVersionPublic, bytes]:
        """The version and its weights bytes, checked against its sha256 (see :meth:`weights_path`)."""
        v = self.get(version_id)
        return v, self._checked(v, lambda: self.store.blobs.get_verified(v.sha256))

    def blob_intact(self, sha256: str) -> bool:
        try:
            self.store.blobs.verified_path(sha256)
            return True
        except (BlobNotFound, BlobCorrupt):
            return False

    def _checked(self, v: ModelVersionPublic, read: Callable[[], T]) -> T:
        try:
            return read()
        except BlobNotFound:
            self.integrity_failures["missing"] += 1
            log.error("weights blob missing", extra={"version": v.id, "sha256": v.sha256})
            raise ServiceUnavailable(f"model version {v.id}: its weights blob is missing from the store; the version "
                                     "is out of service until the blob is restored", code="weights_missing") from None
        except BlobCorrupt as e:
            self.integrity_failures["corrupt"] += 1
            log.error("weights blob fails its sha256 check", extra={"version": v.id, "sha256": v.sha256,
                                                                     "actual": e.actual})
            raise ServiceUnavailable(f"model version {v.id}: its stored weights fail their sha256 check; the version "
                                     "is out of service until the blob is restored", code="weights_corrupt") from None

    # --- production pointers --------------------------------------------------------
    def production_version(self, camera_id: str | None) -> int:
        """Version serving ``camera_id`` now (one read; the default base if no pointer)."""
        if camera_id is not None:
            pointed = self.repo.pointer(camera_id)
            if pointed is not None:
                return pointed
        return self.default_version().id

    def production(self, camera_id: str) -> ProductionPublic:
        pointed = self.repo.pointer(camera_id)
        history = [
            ProductionEvent(
                version_id=r["version_id"],
                previous_version_id=r["previous_version_id"],
                action=r["action"],
                created=r["created"],
            )
            for r in self.repo.history(camera_id)
        ]
        version = pointed if pointed is not None else self.default_version().id
        return ProductionPublic(camera_id=camera_id, version=version, is_default=pointed is None, history=history)

    def promote(self, camera_id: str, version_id: int) -> ProductionPublic:
        """Point ``camera_id`` at ``version_id`` (atomic: one transaction)."""
        v = self.get(version_id)
        if v.status != "accepted":
            raise Conflict(
                f"model version {version_id} is {v.status}; only accepted versions can be promoted",
                code="version_not_accepted",
            )
        if v.camera_id is not None and v.camera_id != camera_id:
            raise BadInput(
                f"model version {version_id} was adapted for camera {v.camera_id!r}, not {camera_id!r}",
                code="version_camera_mismatch",
            )
        self._promote_tx(camera_id, version_id)
        return self.production(camera_id)

    def rollback(self, camera_id: str) -> ProductionPublic:
        """Move the pointer back to the version promoted before the current one.

        The history is append-only; replaying it (promote pushes, rollback pops) gives the
        stack of promotions, so repeated rollbacks walk further back, down to the base.
        """
        with self.db.transaction() as conn:
            events = self.repo.history(camera_id, conn)
            stack: list[int] = []
            for e in events:
                if e["action"] == "promote":
                    stack.append(int(e["version_id"]))
                elif stack:
                    stack.pop()
            if not stack:
                raise Conflict(
                    f"camera {camera_id!r} has no promotion to roll back", code="nothing_to_roll_back"
                )
            target = stack[-2] if len(stack) >= 2 else self.default_version().id
            self.repo.move_pointer(conn, camera_id, target, "rollback")
        return self.production(camera_id)

    def _promote_tx(self, camera_id: str, version_id: int) -> None:
        with self.db.transaction() as conn:
            self.repo.move_pointer(conn, camera_id, version_id, "promote")


def _public(row: Any) -> ModelVersionPublic:
    return ModelVersionPublic(
        id=row["id"],
        parent_id=row["parent_id"],
        camera_id=row["camera_id"],
        clip_ids=loads(row["clip_ids"]),
        source=row["source"],
        status=row["status"],
        config=loads(row["config"]),
        provenance=loads(row["provenance"]),
        gate=loads(row["gate"]),
        sha256=row["sha256"],
        size=row["size"],
        job_id=row["job_id"],
        created=row["created"],
        kind=row["kind"],
        base_id=row["base_id"],
        merged_sha256=row["merged_sha256"] if row["kind"] == "adapter" else row["sha256"],
    )
