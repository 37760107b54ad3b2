"""The model registry's tables: ``model_versions`` (immutable versions, soft-deleted only),
``production`` (one pointer per camera) and ``production_history`` (every move of a pointer,
append-only). A version references its weights blob in ``blob_refs`` from its insert; deleting a
version sets ``deleted`` (its row stays, for lineage) and drops that reference."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

from gfm_service.schemas.models import GateReport, Provenance, VersionKind, VersionSource, VersionStatus
from gfm_service.store.db import Connection, Row, dumps
from gfm_service.store.repositories.base import Repository
from gfm_service.store.repositories.blobs import add_refs, drop_refs

__all__ = ["NewVersion", "VersionRepository", "VersionUsers"]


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
    kind: VersionKind = "full"
    base_id: int | None = None


@dataclass(frozen=True)
class VersionUsers:
    """What keeps a version: cameras whose pointer names it, cameras whose pointer history names it
    (a rollback may return to it), live adapter versions on it as their base, and queued or running
    jobs that start from it."""

    pointers: tuple[str, ...] = ()
    history: tuple[str, ...] = ()
    adapters: tuple[int, ...] = ()
    jobs: tuple[int, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.pointers or self.history or self.adapters or self.jobs)

    def describe(self) -> str:
        parts = [("production of cameras", self.pointers), ("production history of cameras", self.history),
                 ("base of adapter versions", self.adapters), ("starting point of jobs", self.jobs)]
        return "; ".join(f"{what} {list(who)}" for what, who in parts if who)


class VersionRepository(Repository):
    # --- versions ------------------------------------------------------------------------
    def insert(self, conn: Connection, sha256: str, size: int, meta: NewVersion) -> int:
        """Insert a version row for the weights blob ``sha256`` (asserted by the caller before it
        stored the bytes) and its reference to it; returns its new id (the next number)."""
        now = time.time()
        cur = conn.execute(
            "INSERT INTO model_versions (parent_id, camera_id, clip_ids, source, config, provenance,"
            " gate, status, sha256, size, job_id, created, kind, base_id)"
            " VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)"
            " RETURNING id",
            (meta.parent_id, meta.camera_id, dumps(list(meta.clip_ids)), meta.source, dumps(meta.config),
             dumps(meta.provenance.model_dump(mode="json", exclude_none=True)),
             None if meta.gate is None else dumps(meta.gate.model_dump(mode="json")), meta.status, sha256, size,
             meta.job_id, now, meta.kind, meta.base_id),
        )
        version_id = int(cur.fetchone()[0])
        add_refs(conn, "version", version_id, [sha256], now)
        return version_id

    def set_status(self, conn: Connection, version_id: int, status: VersionStatus) -> bool:
        """Set a candidate's status; False when the version is not (or no longer) a candidate."""
        cur = conn.execute("UPDATE model_versions SET status = ? WHERE id = ? AND status = 'candidate'",
                           (status, version_id))
        return cur.rowcount == 1

    def record_merged_sha256(self, conn: Connection, version_id: int, sha256: str) -> bool:
        """Record an adapter version's merged checkpoint digest once; False when one is recorded."""
        cur = conn.execute("UPDATE model_versions SET merged_sha256 = ? WHERE id = ? AND kind = 'adapter'"
                           " AND merged_sha256 IS NULL", (sha256, version_id))
        return cur.rowcount == 1

    def kept(self, conn: Connection) -> dict[int, VersionUsers]:
        """Every version something keeps (:class:`VersionUsers`), read in the caller's transaction."""
        users: dict[int, dict[str, set[Any]]] = {}

        def add(version_id: Any, what: str, who: Any) -> None:
            if version_id is not None:
                users.setdefault(int(version_id), {}).setdefault(what, set()).add(who)

        for r in conn.execute("SELECT camera_id, version_id FROM production").fetchall():
            add(r["version_id"], "pointers", r["camera_id"])
        for r in conn.execute("SELECT camera_id, version_id, previous_version_id FROM production_history").fetchall():
            add(r["version_id"], "history", r["camera_id"])
            add(r["previous_version_id"], "history", r["camera_id"])
        for r in conn.execute("SELECT id, base_id FROM model_versions WHERE deleted = 0 AND base_id IS NOT NULL"
                              ).fetchall():
            add(r["base_id"], "adapters", int(r["id"]))
        for r in conn.execute("SELECT id, spec FROM jobs WHERE state IN ('queued', 'running')").fetchall():
            add(json.loads(r["spec"]).get("base_version"), "jobs", int(r["id"]))
        return {v: VersionUsers(**{what: tuple(sorted(who)) for what, who in kinds.items()})
                for v, kinds in users.items()}

    def delete(self, conn: Connection, version_ids: list[int], now: float) -> list[int]:
        """Soft-delete live versions (the caller checked :meth:`kept`) and drop their weights'
        references (the blobs' grace period starts ``now``); returns the ids deleted."""
        deleted = [v for v in version_ids
                   if conn.execute("UPDATE model_versions SET deleted = 1 WHERE id = ? AND deleted = 0",
                                   (v,)).rowcount == 1]
        drop_refs(conn, "version", deleted, now)
        return deleted

    def adapted(self, conn: Connection) -> list[Row]:
        """Live versions made by adaptation (what retention may delete), newest first."""
        return conn.execute("SELECT id, camera_id, status, created FROM model_versions WHERE deleted = 0 AND"
                            " source = 'adaptation' ORDER BY id DESC").fetchall()

    def get(self, version_id: int, conn: Connection | None = None) -> Row | None:
        """The version's row (JSON columns as text), or None when it does not exist or is deleted
        (inside ``conn``'s transaction when given)."""
        return self._one(conn, "SELECT * FROM model_versions WHERE id = ? AND deleted = 0", (version_id,))

    def list(self, camera_id: str | None = None, status: VersionStatus | None = None) -> list[Row]:
        """Version rows by id: with ``camera_id``, that camera's and the camera-less ones; with
        ``status``, only those."""
        return self._filtered("SELECT * FROM model_versions WHERE deleted = 0",
                              [("(camera_id = ? OR camera_id IS NULL)", camera_id), ("status = ?", status)])

    def find_base(self, sha256: str) -> Row | None:
        """The base version whose weights are ``sha256``, or None."""
        return self.db.query_one("SELECT * FROM model_versions WHERE source = 'base' AND sha256 = ? AND deleted = 0",
                                 (sha256,))

    def find_full(self, sha256: str) -> Row | None:
        """The oldest whole-network version whose weights are ``sha256`` (an adapter's base), or None."""
        return self.db.query_one("SELECT * FROM model_versions WHERE kind = 'full' AND sha256 = ? AND deleted = 0"
                                 " ORDER BY id LIMIT 1", (sha256,))

    def newest_base(self, conn: Connection | None = None) -> Row | None:
        """The newest base version's row, or None when no base is registered (inside ``conn``'s
        transaction when given)."""
        return self._one(conn, "SELECT * FROM model_versions WHERE source = 'base' AND deleted = 0 ORDER BY id DESC"
                               " LIMIT 1")

    # --- production pointers -------------------------------------------------------------
    def pointer(self, camera_id: str, conn: Connection | None = None) -> int | None:
        """The version the camera's pointer names, or None without a pointer (inside ``conn``'s
        transaction when given)."""
        row = self._one(conn, "SELECT version_id FROM production WHERE camera_id = ?", (camera_id,))
        return None if row is None else int(row["version_id"])

    def history(self, camera_id: str, conn: Connection | None = None) -> list[Row]:
        """Every move of the camera's pointer, oldest first (inside ``conn``'s transaction when given)."""
        return self._all(conn, "SELECT * FROM production_history WHERE camera_id = ? ORDER BY id", (camera_id,))

    def move_pointer(self, conn: Connection, camera_id: str, version_id: int, action: str) -> None:
        """Point ``camera_id`` at ``version_id`` and append the move (``action``, the version it
        replaces) to the history."""
        now = time.time()
        previous = self.pointer(camera_id, conn)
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
