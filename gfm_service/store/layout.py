"""The persistence layer of one service process: the metadata database and the blob store.

Embedded default (no settings): ``<data_dir>/gfm.sqlite3`` and ``<data_dir>/blobs/``.
Scale-out: ``database_url`` selects PostgreSQL and ``blob_url`` S3-compatible storage
(docs/SCALING.md); ``data_dir`` then holds only this replica's logs and blob cache.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from gfm_service.store.blobs import BlobRef, Blobs, BlobStore, sha256_hex
from gfm_service.store.db import Database
from gfm_service.store.repositories.blobs import BlobRepository
from gfm_service.store.sqlite_db import SQLiteDatabase

if TYPE_CHECKING:
    from gfm_service.settings import Settings

__all__ = ["DataStore"]


@dataclass(frozen=True)
class DataStore:
    """Both halves of the persistence layer."""

    root: Path
    db: Database
    blobs: Blobs

    def put_blobs(self, datas: Sequence[bytes]) -> list[BlobRef]:
        """Store the blobs of rows that a transaction inserts next (their references go in with
        the rows, :func:`~gfm_service.store.repositories.blobs.add_refs`).

        The blobs are asserted first, in a transaction of their own, and only then written: a
        sweep leaves an asserted blob alone for the grace period, so bytes that this write finds
        already present (a no-op put) cannot be deleted before the rows that use them commit.
        The one way the service stores a blob that a row will use.
        """
        BlobRepository(self.db).assert_blobs({sha256_hex(d): len(d) for d in datas}, time.time())
        return [self.blobs.put(d) for d in datas]

    @classmethod
    def open(cls, root: Path) -> "DataStore":
        """The embedded store: SQLite and local blobs, both in ``root``."""
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        return cls(root=root, db=SQLiteDatabase(root / "gfm.sqlite3"), blobs=BlobStore(root / "blobs"))

    @classmethod
    def from_settings(cls, settings: "Settings") -> "DataStore":
        """The store the settings select (see the module docstring)."""
        root = Path(settings.data_dir)
        root.mkdir(parents=True, exist_ok=True)
        db: Database
        if settings.database_url is None:
            db = SQLiteDatabase(root / "gfm.sqlite3")
        else:
            from gfm_service.store.postgres_db import PostgresDatabase

            db = PostgresDatabase(settings.database_url)
        blobs: Blobs
        if settings.blob_url is None:
            blobs = BlobStore(root / "blobs")
        else:
            from gfm_service.store.s3_blobs import S3BlobStore

            blobs = S3BlobStore(settings.blob_url, root / "blob-cache", settings.s3_endpoint_url, settings.s3_region,
                                cache_bytes=settings.s3_cache_bytes)
        return cls(root=root, db=db, blobs=blobs)
