"""The embedded engine: SQLite in WAL mode, one connection per thread (SQLite connections
must not be shared across threads); :meth:`SQLiteDatabase.transaction` is ``BEGIN
IMMEDIATE``, which takes SQLite's one write lock at once."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from gfm_service.store.db import Database, Dialect
from gfm_service.store.schema import migrate

__all__ = ["SQLITE", "SQLiteDatabase"]

SQLITE = Dialect(name="sqlite", id_column="INTEGER PRIMARY KEY AUTOINCREMENT", real="REAL", blob="BLOB",
                 json_template="json_extract({column}, '$.{key}')")


class SQLiteDatabase(Database):
    dialect = SQLITE
    errors = (sqlite3.Error,)

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.url = f"sqlite:///{self.path}"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        super().__init__()
        migrate(self)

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
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def _execute(self, sql: str, params: Sequence[Any]) -> sqlite3.Cursor:
        return self._conn().execute(sql, tuple(params))

    def columns(self, table: str) -> set[str]:
        return {r["name"] for r in self._conn().execute(f"PRAGMA table_info({table})")}
