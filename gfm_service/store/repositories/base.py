"""What every repository shares: the database, and reads that run either on their own
(autocommit, ``self.db``) or inside the caller's write transaction (its ``conn``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from gfm_service.store.db import Connection, Database, Row

__all__ = ["Repository"]


class Repository:
    """The SQL of some tables over one :class:`Database` (either engine)."""

    def __init__(self, db: Database) -> None:
        self.db = db

    def _one(self, conn: Connection | None, sql: str, params: Sequence[Any] = ()) -> Row | None:
        """The first row of a read: inside ``conn``'s transaction, or on ``self.db`` when None."""
        return self.db.query_one(sql, params) if conn is None else conn.execute(sql, params).fetchone()

    def _all(self, conn: Connection | None, sql: str, params: Sequence[Any] = ()) -> list[Row]:
        """All rows of a read: inside ``conn``'s transaction, or on ``self.db`` when None."""
        return self.db.query(sql, params) if conn is None else conn.execute(sql, params).fetchall()

    def _filtered(self, sql: str, filters: Sequence[tuple[str, Any]]) -> list[Row]:
        """Rows of ``sql`` (a SELECT ending in a WHERE clause) AND each ``(condition, value)`` of
        ``filters`` whose value is not None (a ``?`` condition), by id."""
        used = [(condition, value) for condition, value in filters if value is not None]
        sql += "".join(f" AND {condition}" for condition, _ in used)
        return self.db.query(sql + " ORDER BY id", tuple(value for _, value in used))
