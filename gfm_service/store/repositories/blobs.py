"""The ``blobs`` and ``blob_refs`` tables: which blobs exist, which rows use them, and since
when an unused one has been unused (the garbage collector's input).

The protocol (docs/ARCHITECTURE.md, "Blob references and the sweep"): a writer *asserts* its
blobs (:meth:`BlobRepository.assert_blobs`, touching them) in a transaction of its own before
it stores their bytes, then inserts its rows and their references (:func:`add_refs`) in one
transaction; dropping a row drops its references (:func:`drop_refs`) and touches the blobs it
used. The sweep deletes, under the write lock, only blobs that no reference names and that
nobody touched for the grace period, so a blob asserted by a writer stays for at least that
long whatever a concurrent sweep does.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Literal

from gfm_service.store.blobs import BlobSwept
from gfm_service.store.db import Connection
from gfm_service.store.repositories.base import Repository

__all__ = ["BlobRepository", "BlobSwept", "RefKind", "add_refs", "drop_refs"]

RefKind = Literal["frame", "clip", "version"]

_CHUNK = 500  # digests per statement: well within both engines' bound on parameters


def _chunks(digests: Iterable[str]) -> Iterable[list[str]]:
    unique = sorted(set(digests))
    for i in range(0, len(unique), _CHUNK):
        yield unique[i:i + _CHUNK]


def _touch(conn: Connection, digests: Sequence[str], now: float) -> int:
    """Set ``touched`` of the known ``digests`` (distinct) to ``now``; returns how many are known."""
    marks = ", ".join("?" * len(digests))
    return conn.execute(f"UPDATE blobs SET touched = ? WHERE sha256 IN ({marks})", (now, *digests)).rowcount


def add_refs(conn: Connection, kind: RefKind, owner_id: int, digests: Iterable[str], now: float) -> None:
    """Record that row ``kind``/``owner_id`` uses the blobs ``digests`` and touch them, inside
    the transaction that writes the row.

    Raises:
        BlobSwept: a digest was never asserted or has been swept since (the caller's
            transaction then rolls back, so no row names a missing blob).
    """
    for chunk in _chunks(digests):
        if _touch(conn, chunk, now) != len(chunk):
            raise BlobSwept(f"a blob of {kind} {owner_id} is not (or no longer) in the store's blob table")
        rows = ", ".join("(?, ?, ?)" for _ in chunk)
        conn.execute(f"INSERT INTO blob_refs (kind, owner_id, sha256) VALUES {rows}",
                     tuple(v for sha in chunk for v in (kind, owner_id, sha)))


def drop_refs(conn: Connection, kind: RefKind, owner_ids: Sequence[int], now: float) -> None:
    """Drop the references of the rows ``kind``/``owner_ids`` (being deleted in the caller's
    transaction) and touch the blobs they used: their grace period starts now."""
    for i in range(0, len(owner_ids), _CHUNK):
        ids = list(owner_ids[i:i + _CHUNK])
        marks = ", ".join("?" * len(ids))
        used = [r[0] for r in conn.execute(f"SELECT DISTINCT sha256 FROM blob_refs WHERE kind = ? AND owner_id IN "
                                           f"({marks})", (kind, *ids)).fetchall()]
        conn.execute(f"DELETE FROM blob_refs WHERE kind = ? AND owner_id IN ({marks})", (kind, *ids))
        for chunk in _chunks(used):
            _touch(conn, chunk, now)


class BlobRepository(Repository):
    def assert_blobs(self, sizes: Mapping[str, int], now: float) -> None:
        """Record (or touch) the blobs ``sizes`` (digest -> bytes) in a transaction of their own,
        committed before their bytes are stored: from here a sweep leaves them alone for the
        grace period."""
        with self.db.transaction() as conn:
            for chunk in _chunks(sizes):
                rows = ", ".join("(?, ?, ?)" for _ in chunk)
                conn.execute(f"INSERT INTO blobs (sha256, touched, size) VALUES {rows} ON CONFLICT(sha256) DO UPDATE"
                             " SET touched = excluded.touched, size = excluded.size",
                             tuple(v for sha in chunk for v in (sha, now, sizes[sha])))

    def adopt(self, conn: Connection, inventory: Iterable[tuple[str, int]], now: float) -> int:
        """Record blobs found in the store (``(digest, bytes)``) that the table does not know
        (stored before it existed), touched ``now``, and the size of known ones recorded without
        (before migration 5); returns how many were new."""
        sizes = dict(inventory)
        unsized = {str(r[0]) for r in conn.execute("SELECT sha256 FROM blobs WHERE size IS NULL").fetchall()}
        for sha in unsized & sizes.keys():
            conn.execute("UPDATE blobs SET size = ? WHERE sha256 = ?", (sizes[sha], sha))
        added = 0
        for chunk in _chunks(sizes):
            rows = ", ".join("(?, ?, ?)" for _ in chunk)
            added += conn.execute(f"INSERT INTO blobs (sha256, touched, size) VALUES {rows} ON CONFLICT(sha256)"
                                  " DO NOTHING", tuple(v for sha in chunk for v in (sha, now, sizes[sha]))).rowcount
        return added

    def expired(self, conn: Connection, cutoff: float, limit: int) -> list[str]:
        """Up to ``limit`` blobs that no reference names and nobody touched since ``cutoff``."""
        rows = conn.execute("SELECT sha256 FROM blobs b WHERE touched < ? AND NOT EXISTS"
                            " (SELECT 1 FROM blob_refs r WHERE r.sha256 = b.sha256) ORDER BY touched LIMIT ?",
                            (cutoff, limit)).fetchall()
        return [str(r[0]) for r in rows]

    def forget(self, conn: Connection, digests: Sequence[str]) -> None:
        """Remove deleted blobs from the table."""
        for chunk in _chunks(digests):
            conn.execute(f"DELETE FROM blobs WHERE sha256 IN ({', '.join('?' * len(chunk))})", tuple(chunk))

    def referenced(self, sha256: str) -> bool:
        """Whether any row uses the blob ``sha256``."""
        return self.db.query_one("SELECT 1 FROM blob_refs WHERE sha256 = ? LIMIT 1", (sha256,)) is not None
