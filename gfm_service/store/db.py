"""The metadata database interface, shared by its two engines (SQLite embedded, PostgreSQL
for several replicas).

The SQL lives in the repositories (:mod:`gfm_service.store.repositories`, one per entity:
cameras, clips, streams, jobs, versions), which the services call. It is one dialect, the
common subset of both engines: ``?`` placeholders (translated for psycopg), ``INSERT ...
RETURNING id``, ``INSERT ... ON CONFLICT ... DO UPDATE``, no engine functions except through
:class:`Dialect`. Rows answer both ``row[0]`` and ``row["name"]``. A write
:meth:`Database.transaction` holds the database's one write lock from its first statement
(SQLite ``BEGIN IMMEDIATE``; on PostgreSQL a transaction advisory lock), so a read and the
write that depends on it (the queue limit, the next version number, a pointer's history) are
atomic on both engines and across replicas; repository methods that take the transaction's
``conn`` run inside it.

Tables (all timestamps are UNIX seconds, JSON columns hold documents): the schema and its
numbered migrations are :mod:`gfm_service.store.schema`.
"""

from __future__ import annotations

import json
import os
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["Connection", "Database", "Dialect", "Row", "dumps", "loads"]


def dumps(obj: Any) -> str:
    """JSON text for a column (compact, sorted keys so equal documents compare equal)."""
    return json.dumps(obj, separators=(",", ":"), sort_keys=True)


def loads(text: str | None) -> Any:
    """Inverse of :func:`dumps`; ``None`` stays ``None``."""
    return None if text is None else json.loads(text)


class Row(Protocol):
    """A result row: by position or by column name (``sqlite3.Row`` and the PostgreSQL rows)."""

    def __getitem__(self, key: int | str) -> Any: ...

    def keys(self) -> list[str]: ...


class Cursor(Protocol):
    rowcount: int

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...


class Connection(Protocol):
    """What a transaction body gets: ``execute`` with ``?`` placeholders."""

    def execute(self, sql: str, params: Sequence[Any] = ...) -> Cursor: ...


@dataclass(frozen=True)
class Dialect:
    """The few places where the engines' SQL differs (DDL types, JSON field access)."""

    name: str
    id_column: str  # an auto-numbered primary key that never reuses a number
    real: str  # a float64 column
    blob: str
    json_template: str  # "{column}" / "{key}" -> the text of a top-level key of a JSON text column

    def json_field(self, column: str, key: str) -> str:
        """SQL for the text value of top-level ``key`` in JSON text ``column`` (trusted names only)."""
        return self.json_template.format(column=column, key=key)

    def ddl(self, template: str) -> str:
        """``template`` with ``{id}``, ``{real}`` and ``{blob}`` replaced by this engine's types."""
        return template.format(id=self.id_column, real=self.real, blob=self.blob)


class Database(ABC):
    """Thread-safe access to the metadata database (one connection per thread)."""

    dialect: Dialect
    url: str
    errors: tuple[type[BaseException], ...]  # the engine's error classes (readiness)

    @abstractmethod
    def transaction(self) -> AbstractContextManager[Connection]:
        """A write transaction holding the write lock: commits on success, rolls back on any exception."""

    @abstractmethod
    def _execute(self, sql: str, params: Sequence[Any]) -> Cursor:
        """One statement outside a transaction (autocommit)."""

    @abstractmethod
    def columns(self, table: str) -> set[str]:
        """The column names of ``table`` (migrations of older databases)."""

    def __init__(self) -> None:
        self._local = threading.local()  # one connection per thread: ``self._local.conn``

    def close(self) -> None:
        """Close this thread's connection."""
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[Any]:
        """Run a read and return all rows."""
        return self._execute(sql, params).fetchall()

    def query_one(self, sql: str, params: Sequence[Any] = ()) -> Any:
        """Run a read and return the first row (or None)."""
        return self._execute(sql, params).fetchone()

    def writable(self) -> bool:
        """Whether a write commits now: rewrites the ``probe`` row with 4 KiB (a full disk shows)."""
        try:
            with self.transaction() as conn:
                conn.execute("INSERT INTO probe (id, at, pad) VALUES (1, ?, ?) ON CONFLICT(id)"
                             " DO UPDATE SET at = excluded.at, pad = excluded.pad", (time.time(), os.urandom(4096)))
            return True
        except self.errors:
            return False


def iter_statements(script: str) -> Iterator[str]:
    """The statements of a ``;``-separated DDL script (no ``;`` inside literals there)."""
    for part in script.split(";"):
        if part.strip():
            yield part.strip()
