"""SQLite metadata database (WAL mode), one connection per thread.

Tables (all timestamps are UNIX seconds, JSON columns hold documents):

- ``cameras``: id, spec JSON, created, updated.
- ``clips``: id, camera_id, sha256 of the upload, n_frames, moving_triplets, width, height, frames JSON
  (list of frame blob digests), poses JSON or NULL, timestamps JSON or NULL, created.
- ``model_versions``: id (AUTOINCREMENT: numbers only go up, never reused), parent_id,
  camera_id, clip_ids JSON, source (base/import/adaptation), config JSON, provenance JSON,
  gate JSON, status (candidate/rejected/accepted), sha256, size, job_id, created, deleted.
- ``production``: one row per camera (camera_id, version_id, updated);
  ``production_history``: every move of a pointer.
- ``jobs``: the adaptation state machine and its progress.
- ``stream_frames``: the bounded rolling buffer per camera; ``stream_state``: frames
  that arrived since the last stream snapshot (for the online cadence).
- ``probe``: one row the readiness probe rewrites (so ``/readyz`` really writes).

Jobs carry a lease (``lease_s``, ``lease_expires_at``): the server running a job renews it
with heartbeats; a ``running`` job whose lease expired is one nobody is running any more.
Columns added after a data dir was created are added by :data:`MIGRATIONS` on open.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["Database", "dumps", "loads"]

SCHEMA = """
CREATE TABLE IF NOT EXISTS cameras (
    id TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    created REAL NOT NULL,
    updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS clips (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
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
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS model_versions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    parent_id INTEGER REFERENCES model_versions(id),
    camera_id TEXT REFERENCES cameras(id),
    clip_ids TEXT NOT NULL,
    source TEXT NOT NULL,
    config TEXT NOT NULL,
    provenance TEXT NOT NULL,
    gate TEXT,
    status TEXT NOT NULL CHECK (status IN ('candidate', 'rejected', 'accepted')),
    sha256 TEXT NOT NULL,
    size INTEGER NOT NULL,
    job_id INTEGER,
    created REAL NOT NULL,
    deleted INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS production (
    camera_id TEXT PRIMARY KEY REFERENCES cameras(id),
    version_id INTEGER NOT NULL REFERENCES model_versions(id),
    updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS production_history (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    camera_id TEXT NOT NULL,
    version_id INTEGER NOT NULL,
    previous_version_id INTEGER,
    action TEXT NOT NULL,
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    camera_id TEXT NOT NULL REFERENCES cameras(id),
    spec TEXT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'rejected',
                                          'failed', 'cancelled', 'interrupted')),
    step INTEGER NOT NULL DEFAULT 0,
    total INTEGER NOT NULL,
    terms TEXT,
    steps_per_s REAL,
    eta_s REAL,
    gate TEXT,
    version_id INTEGER,
    error TEXT,
    retry_of INTEGER,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    run_token TEXT,
    lease_s REAL,
    lease_expires_at REAL,
    created REAL NOT NULL,
    started REAL,
    finished REAL,
    updated REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS stream_frames (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    camera_id TEXT NOT NULL REFERENCES cameras(id),
    timestamp REAL,
    pose TEXT,
    sha256 TEXT NOT NULL,
    width INTEGER NOT NULL,
    height INTEGER NOT NULL,
    created REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS stream_state (
    camera_id TEXT PRIMARY KEY REFERENCES cameras(id),
    arrived_since_snapshot INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS probe (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    at REAL NOT NULL,
    pad BLOB
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state);
CREATE INDEX IF NOT EXISTS frames_camera ON stream_frames(camera_id, id);
CREATE INDEX IF NOT EXISTS versions_camera ON model_versions(camera_id);
"""


MIGRATIONS: tuple[tuple[str, str, str], ...] = (
    ("jobs", "lease_s", "ALTER TABLE jobs ADD COLUMN lease_s REAL"),
    ("jobs", "lease_expires_at", "ALTER TABLE jobs ADD COLUMN lease_expires_at REAL"),
)
"""(table, column, DDL) applied when the column is missing (data dirs of older versions)."""


def dumps(obj: Any) -> str:
    """JSON text for a column (compact, sorted keys so equal documents compare equal)."""
    return json.dumps(obj, separators=(",", ":"), sort_keys=True)


def loads(text: str | None) -> Any:
    """Inverse of :func:`dumps`; ``None`` stays ``None``."""
    return None if text is None else json.loads(text)


class Database:
    """Thread-safe access to the metadata database.

    Each thread gets its own connection (SQLite connections must not be shared across
    threads); :meth:`transaction` opens ``BEGIN IMMEDIATE`` so that reads and the write
    that depends on them (e.g. allocating a version number) happen under one write lock.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        conn = self._conn()
        conn.executescript(SCHEMA)  # idempotent; executescript manages its own commit
        self._migrate(conn)

    @staticmethod
    def _migrate(conn: sqlite3.Connection) -> None:
        for table, column, ddl in MIGRATIONS:
            columns = {r["name"] for r in conn.execute(f"PRAGMA table_info({table})")}
            if column not in columns:
                try:
                    conn.execute(ddl)
                except sqlite3.OperationalError as e:  # another process added it first
                    if "duplicate column" not in str(e):
                        raise

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")
            conn.execute("PRAGMA busy_timeout=30000")
            self._local.conn = conn
        return conn

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """A write transaction: commits on success, rolls back on any exception."""
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def query(self, sql: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        """Run a read and return all rows."""
        return self._conn().execute(sql, params).fetchall()

    def query_one(self, sql: str, params: tuple[Any, ...] = ()) -> sqlite3.Row | None:
        return self._conn().execute(sql, params).fetchone()

    def writable(self) -> bool:
        """Whether a write commits now: rewrites the ``probe`` row (4 KiB, so a full disk
        shows; SQLite reports it as ``SQLITE_FULL``)."""
        try:
            with self.transaction() as conn:
                conn.execute("INSERT INTO probe (id, at, pad) VALUES (1, ?, randomblob(4096)) ON CONFLICT(id)"
                             " DO UPDATE SET at = excluded.at, pad = excluded.pad", (time.time(),))
            return True
        except sqlite3.Error:
            return False

    def close(self) -> None:
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None
