"""Persistence: SQLite metadata (WAL) and the content-addressed blob store, in one data dir."""

from gfm_service.store.blobs import BlobCorrupt, BlobNotFound, BlobRef, BlobStore, sha256_hex
from gfm_service.store.db import Database, dumps, loads
from gfm_service.store.layout import DataStore

__all__ = ["BlobCorrupt", "BlobNotFound", "BlobRef", "BlobStore", "DataStore", "Database", "dumps", "loads", "sha256_hex"]
