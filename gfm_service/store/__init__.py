"""Persistence: the metadata database (SQLite embedded, or PostgreSQL) and the content-addressed
blob store (local files, or S3-compatible object storage), selected by the settings. Every SQL
statement of the service is in :mod:`gfm_service.store.repositories` (one class per entity)."""

from gfm_service.store.blobs import BlobCorrupt, BlobNotFound, BlobRef, BlobStore, sha256_hex
from gfm_service.store.db import Database, dumps, loads
from gfm_service.store.layout import DataStore

__all__ = ["BlobCorrupt", "BlobNotFound", "BlobRef", "BlobStore", "DataStore", "Database", "dumps", "loads", "sha256_hex"]
