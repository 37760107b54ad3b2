"""The schema as numbered migrations, applied in order on open, for both engines.

``schema_version`` records every applied step (version, description, time). Opening a
database applies the steps it lacks, each in its own write transaction together with its
``schema_version`` row, so concurrent replicas starting on one PostgreSQL apply each step
once (the write lock serialises them) and a crash leaves no half-applied step (both
engines have transactional DDL). A database whose version is newer than this build's is
refused: an older replica must not write a schema it does not know.

To change the schema, append a :class:`Migration`; never edit an applied one.

Tables:

- ``cameras``: id, spec JSON, created, updated.
- ``clips``: id, camera_id, sha256 of the upload, n_frames, moving_triplets, width, height, frames JSON
  (list of frame blob digests), poses JSON or NULL, timestamps JSON or NULL, created.
- ``model_versions``: id (auto-numbered: only goes up, never reused), parent_id, camera_id, clip_ids
  JSON, source (base/import/adaptation), config JSON, provenance JSON, gate JSON, status
  (candidate/rejected/accepted), sha256, size, job_id, created, deleted; kind (``full``: a whole
  network; ``adapter``: the adapter's parameters only, on the full version ``base_id``), merged_sha256
  (an adapter's: the sha256 of the whole checkpoint its default download is).
- ``production``: one row per camera (camera_id, version_id, updated); ``production_history``:
  every move of a pointer.
- ``jobs``: the adaptation state machine, its progress and its lease (``lease_s``,
  ``lease_expires_at``: renewed by the runner's heartbeats; a ``running`` job whose lease
  expired is one nobody runs any more).
- ``stream_frames``: the bounded rolling buffer per camera; ``stream_state``: frames that
  arrived since the last stream snapshot (for the online cadence).
- ``probe``: one row the readiness probe rewrites (so ``/readyz`` really writes).
- ``blobs``: every blob the service stored (sha256, ``touched``: when a writer last asserted it or it
  last lost a reference; the garbage collector's grace period runs from there; ``size`` in bytes,
  for ``GET /v1/storage``); ``blob_refs``: which
  row uses which blob (``kind`` frame / clip / version, ``owner_id`` the row's id), written in the
  transaction of the row itself (docs/ARCHITECTURE.md, "Blob references and the sweep").
- ``leases``: named leases with a holder and an expiry (one replica at a time runs the sweep).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from gfm_service.store.db import Connection, Database, Dialect, iter_statements, loads

__all__ = ["MIGRATIONS", "Migration", "SchemaTooNew", "migrate", "schema_version"]

log = logging.getLogger("gfm_service.schema")

_BASELINE = """
CREATE TABLE IF NOT EXISTS cameras (
    id TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    created {real} NOT NULL,
    updated {real} NOT NULL
);
CREATE TABLE IF NOT EXISTS clips (
    id {id},
    camera_id TEXT NOT NULL REFERENCES cameras(id),
    sha256 TEXT NOT NULL,
    size INTEGER NOT NULL,
    n_frames INTEGER NOT NULL,
    moving_triplets INTEGER NOT NULL,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    frames TEXT NOT NULL,
    poses TEXT,
    timestamps TEXT,
    created {real} NOT NULL
);
CREATE TABLE IF NOT EXISTS model_versions (
    id {id},
    parent_id BIGINT REFERENCES model_versions(id),
    camera_id TEXT REFERENCES cameras(id),
    clip_ids TEXT NOT NULL,
    source TEXT NOT NULL,
    config TEXT NOT NULL,
    provenance TEXT NOT NULL,
    gate TEXT,
    status TEXT NOT NULL CHECK (status IN ('candidate', 'rejected', 'accepted')),
    sha256 TEXT NOT NULL,
    size BIGINT NOT NULL,
    job_id BIGINT,
    created {real} NOT NULL,
    deleted INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS production (
    camera_id TEXT PRIMARY KEY REFERENCES cameras(id),
    version_id BIGINT NOT NULL REFERENCES model_versions(id),
    updated {real} NOT NULL
);
CREATE TABLE IF NOT EXISTS production_history (
    id {id},
    camera_id TEXT NOT NULL,
    version_id BIGINT NOT NULL,
    previous_version_id BIGINT,
    action TEXT NOT NULL,
    created {real} NOT NULL
);
CREATE TABLE IF NOT EXISTS jobs (
    id {id},
    camera_id TEXT NOT NULL REFERENCES cameras(id),
    spec TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'rejected',
                                          'failed', 'cancelled', 'interrupted')),
    step INTEGER NOT NULL DEFAULT 0,
    total INTEGER NOT NULL,
    terms TEXT,
    steps_per_s {real},
    eta_s {real},
    gate TEXT,
    version_id BIGINT,
    error TEXT,
    retry_of BIGINT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    run_token TEXT,
    created {real} NOT NULL,
    started {real},
    finished {real},
    updated {real} NOT NULL
);
CREATE TABLE IF NOT EXISTS stream_frames (
    id {id},
    camera_id TEXT NOT NULL REFERENCES cameras(id),
    timestamp {real},
    pose TEXT,
    sha256 TEXT NOT NULL,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    created {real} NOT NULL
);
CREATE TABLE IF NOT EXISTS stream_state (
    camera_id TEXT PRIMARY KEY REFERENCES cameras(id),
    arrived_since_snapshot INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS probe (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    at {real} NOT NULL,
    pad {blob}
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state);
CREATE INDEX IF NOT EXISTS frames_camera ON stream_frames(camera_id, id);
CREATE INDEX IF NOT EXISTS versions_camera ON model_versions(camera_id);
"""
"""The schema of the first release (``IF NOT EXISTS``: SQLite data dirs made before
``schema_version`` existed already hold these tables)."""


@dataclass(frozen=True)
class Migration:
    version: int
    description: str
    apply: Callable[[Database, Connection], None]


def _baseline(db: Database, conn: Connection) -> None:
    for statement in iter_statements(db.dialect.ddl(_BASELINE)):
        conn.execute(statement)


def _add_columns(table: str, columns: dict[str, str]) -> Callable[[Database, Connection], None]:
    """A step adding ``columns`` (name -> DDL type template) where missing: data dirs made
    before ``schema_version`` may or may not have them."""

    def apply(db: Database, conn: Connection) -> None:
        present = db.columns(table)
        for name, kind in columns.items():
            if name not in present:
                conn.execute(f"ALTER TABLE {table} ADD COLUMN {name} {db.dialect.ddl(kind)}")

    return apply


def _adapter_versions(db: Database, conn: Connection) -> None:
    _add_columns("model_versions", {"kind": "TEXT NOT NULL DEFAULT 'full'",
                                    "base_id": "BIGINT REFERENCES model_versions(id)", "merged_sha256": "TEXT"})(db, conn)
    conn.execute("CREATE INDEX IF NOT EXISTS versions_sha256 ON model_versions(sha256)")  # an adapter's base by digest


_BLOB_REFS = """
CREATE TABLE blobs (
    sha256 TEXT PRIMARY KEY,
    touched {real} NOT NULL
);
CREATE TABLE blob_refs (
    kind TEXT NOT NULL CHECK (kind IN ('frame', 'clip', 'version')),
    owner_id BIGINT NOT NULL,
    sha256 TEXT NOT NULL,
    PRIMARY KEY (kind, owner_id, sha256)
);
CREATE INDEX blob_refs_sha256 ON blob_refs(sha256);
CREATE TABLE leases (
    name TEXT PRIMARY KEY,
    holder TEXT NOT NULL,
    expires_at {real} NOT NULL
)
"""


def _blob_refs(db: Database, conn: Connection) -> None:
    """The reference table, backfilled from the rows that use blobs today (every buffered frame,
    every clip's frames, every live version's weights); each referenced blob is touched now."""
    for statement in iter_statements(db.dialect.ddl(_BLOB_REFS)):
        conn.execute(statement)
    conn.execute("INSERT INTO blob_refs (kind, owner_id, sha256) SELECT 'frame', id, sha256 FROM stream_frames")
    conn.execute("INSERT INTO blob_refs (kind, owner_id, sha256) SELECT 'version', id, sha256 FROM model_versions"
                 " WHERE deleted = 0")
    for row in conn.execute("SELECT id, frames FROM clips").fetchall():  # a JSON list: parsed here, not in SQL
        for sha in sorted(set(loads(row["frames"]))):
            conn.execute("INSERT INTO blob_refs (kind, owner_id, sha256) VALUES ('clip', ?, ?)", (row["id"], sha))
    conn.execute("INSERT INTO blobs (sha256, touched) SELECT DISTINCT sha256, ? FROM blob_refs", (time.time(),))


MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "baseline schema", _baseline),
    Migration(2, "job leases", _add_columns("jobs", {"lease_s": "{real}", "lease_expires_at": "{real}"})),
    Migration(3, "adapter versions", _adapter_versions),
    Migration(4, "blob references, sweep lease", _blob_refs),
    # NULL for blobs stored before: the next sweep's adoption fills them in from the store's listing
    Migration(5, "blob sizes", _add_columns("blobs", {"size": "BIGINT"})),
)


class SchemaTooNew(RuntimeError):
    """The database was migrated by a newer build than this one."""


def schema_version(db: Database) -> int:
    row = db.query_one("SELECT MAX(version) FROM schema_version")
    return 0 if row is None or row[0] is None else int(row[0])


def migrate(db: Database) -> int:
    """Apply the missing steps of :data:`MIGRATIONS`; returns the version now in force."""
    latest = MIGRATIONS[-1].version
    with db.transaction() as conn:
        conn.execute(db.dialect.ddl("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY,"
                                    " description TEXT NOT NULL, applied {real} NOT NULL)"))
    for step in MIGRATIONS:
        with db.transaction() as conn:  # the write lock: one replica applies each step
            row = conn.execute("SELECT MAX(version) FROM schema_version").fetchone()
            current = 0 if row[0] is None else int(row[0])
            if current > latest:
                raise SchemaTooNew(f"database schema version {current} is newer than this build's {latest}: "
                                   "upgrade this replica")
            if step.version <= current:
                continue
            step.apply(db, conn)
            conn.execute("INSERT INTO schema_version (version, description, applied) VALUES (?, ?, ?)",
                         (step.version, step.description, time.time()))
            log.info("schema migrated", extra={"version": step.version, "step": step.description,
                                               "engine": db.dialect.name})
    return latest
