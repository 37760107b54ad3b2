"""The model registry: immutable versions in the blob store, per-camera production pointers.

Version numbers come from the database's auto-numbered key (SQLite ``AUTOINCREMENT``,
PostgreSQL identity) inside the registering transaction, so they only go up and are never reused. Weights blobs are written (atomically) before the
row, so a row always points at a complete blob. Deletes would be soft (``deleted`` flag).
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from gfm_service.errors import BadInput, Conflict, NotFound, ServiceUnavailable
from gfm_service.schemas.models import (
    GateReport,
    ModelVersionPublic,
    ProductionEvent,
    ProductionPublic,
    Provenance,
    VersionSource,
    VersionStatus,
)
from gfm_service.services.weights import load_weights_bytes, provenance_of
from gfm_service.store import BlobCorrupt, BlobNotFound, DataStore, dumps, loads

T = TypeVar("T")
log = logging.getLogger("gfm_service.registry")

__all__ = ["ModelRegistry", "NewVersion", "insert_version", "move_pointer"]


@dataclass(frozen=True)
class NewVersion:
    """Everything recorded about a version, besides its weights bytes."""

    source: VersionSource
    status: VersionStatus
    config: dict[str, Any]
    provenance: Provenance
    parent_id: int | None = None
    camera_id: str | None = None
    clip_ids: tuple[int, ...] = ()
    gate: GateReport | None = None
    job_id: int | None = None


class ModelRegistry:
    def __init__(self, store: DataStore) -> None:
        self.store = store
        self.db = store.db
        self.integrity_failures: collections.Counter[str] = collections.Counter()  # reason -> count (metrics)

    # --- versions -------------------------------------------------------------------
    def register(self, weights: bytes, meta: NewVersion) -> ModelVersionPublic:
        """Store the weights blob, then allocate the next version id and insert the row."""
        ref = self.store.blobs.put(weights)
        with self.db.transaction() as conn:
            version_id = insert_version(conn, ref.sha256, ref.size, meta)
        return self.get(version_id)

    def import_weights(self, data: bytes, camera_id: str | None, parent_id: int | None,
                       note: str | None) -> ModelVersionPublic:
        """Validate uploaded checkpoint bytes and register them as an accepted version.

        Nothing is written unless the camera and parent exist and the weights load.
        """
        if camera_id is not None and self.db.query_one("SELECT 1 FROM cameras WHERE id = ?", (camera_id,)) is None:
            raise NotFound(f"camera {camera_id!r} does not exist", code="camera_not_found")
        if parent_id is not None:
            self.get(parent_id)
        loaded = load_weights_bytes(data)
        provenance = provenance_of(loaded.provenance, source="import", note=note)
        return self.register(data, NewVersion(source="import", status="accepted", config=loaded.config,
                                              provenance=provenance, parent_id=parent_id, camera_id=camera_id))

    def set_status(self, version_id: int, status: VersionStatus) -> ModelVersionPublic:
        """The one change a version allows: a ``candidate`` becomes ``accepted`` or ``rejected``."""
        with self.db.transaction() as conn:
            cur = conn.execute(
                "UPDATE model_versions SET status = ? WHERE id = ? AND status = 'candidate'", (status, version_id)
            )
            if cur.rowcount != 1:
                raise Conflict(f"model version {version_id} is not a candidate", code="version_not_candidate")
        return self.get(version_id)

    def get(self, version_id: int) -> ModelVersionPublic:
        row = self.db.query_one("SELECT * FROM model_versions WHERE id = ? AND deleted = 0", (version_id,))
        if row is None:
            raise NotFound(f"model version {version_id} does not exist", code="version_not_found")
        return _public(row)

    def list(self, camera_id: str | None = None, status: VersionStatus | None = None) -> list[ModelVersionPublic]:
        sql, params = "SELECT * FROM model_versions WHERE deleted = 0", []
        if camera_id is not None:
            sql += " AND (camera_id = ? OR camera_id IS NULL)"
            params.append(camera_id)
        if status is not None:
            sql += " AND status = ?"
            params.append(status)
        return [_public(r) for r in self.db.query(sql + " ORDER BY id", tuple(params))]

    def find_base(self, sha256: str) -> ModelVersionPublic | None:
        row = self.db.query_one(
            "SELECT * FROM model_versions WHERE source = 'base' AND sha256 = ? AND deleted = 0", (sha256,)
        )
        return None if row is None else _public(row)

    def default_version(self) -> ModelVersionPublic:
        """The newest base version: what a camera without a production pointer uses."""
        row = self.db.query_one(
            "SELECT * FROM model_versions WHERE source = 'base' AND deleted = 0 ORDER BY id DESC LIMIT 1"
        )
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
            row = self.db.query_one("SELECT version_id FROM production WHERE camera_id = ?", (camera_id,))
            if row is not None:
                return int(row["version_id"])
        return self.default_version().id

    def production(self, camera_id: str) -> ProductionPublic:
        row = self.db.query_one("SELECT version_id FROM production WHERE camera_id = ?", (camera_id,))
        history = [
            ProductionEvent(
                version_id=r["version_id"],
                previous_version_id=r["previous_version_id"],
                action=r["action"],
                created=r["created"],
            )
            for r in self.db.query(
                "SELECT * FROM production_history WHERE camera_id = ? ORDER BY id", (camera_id,)
            )
        ]
        version = int(row["version_id"]) if row is not None else self.default_version().id
        return ProductionPublic(camera_id=camera_id, version=version, is_default=row is None, history=history)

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
            events = conn.execute(
                "SELECT version_id, action FROM production_history WHERE camera_id = ? ORDER BY id",
                (camera_id,),
            ).fetchall()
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
            self._move(conn, camera_id, target, "rollback")
        return self.production(camera_id)

    def _promote_tx(self, camera_id: str, version_id: int) -> None:
        with self.db.transaction() as conn:
            self._move(conn, camera_id, version_id, "promote")

    @staticmethod
    def _move(conn: Any, camera_id: str, version_id: int, action: str) -> None:
        now = time.time()
        row = conn.execute("SELECT version_id FROM production WHERE camera_id = ?", (camera_id,)).fetchone()
        previous = None if row is None else int(row["version_id"])
        conn.execute(
            "INSERT INTO production_history (camera_id, version_id, previous_version_id, action, created)"
            " VALUES (?,?,?,?,?)",
            (camera_id, version_id, previous, action, now),
        )
        conn.execute(
            "INSERT INTO production (camera_id, version_id, updated) VALUES (?,?,?) "
            "ON CONFLICT(camera_id) DO UPDATE SET version_id = excluded.version_id, updated = excluded.updated",
            (camera_id, version_id, now),
        )


def insert_version(conn: Any, sha256: str, size: int, meta: NewVersion) -> int:
    """Insert a version row inside the caller's transaction; returns its new id."""
    cur = conn.execute(
        "INSERT INTO model_versions (parent_id, camera_id, clip_ids, source, config, provenance,"
        " gate, status, sha256, size, job_id, created) VALUES (?,?,?,?,?,?,?,?,?,?,?,?) RETURNING id",
        (meta.parent_id, meta.camera_id, dumps(list(meta.clip_ids)), meta.source, dumps(meta.config),
         dumps(meta.provenance.model_dump(mode="json", exclude_none=True)),
         None if meta.gate is None else dumps(meta.gate.model_dump(mode="json")), meta.status, sha256, size,
         meta.job_id, time.time()),
    )
    return int(cur.fetchone()[0])


def move_pointer(conn: Any, camera_id: str, version_id: int, action: str) -> None:
    """Move ``camera_id``'s production pointer inside the caller's transaction (and log it)."""
    ModelRegistry._move(conn, camera_id, version_id, action)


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
    )
