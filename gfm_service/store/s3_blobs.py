"""Content-addressed blob store on S3-compatible object storage (AWS S3, MinIO, Ceph RGW).

Same contract as the local :class:`~gfm_service.store.blobs.BlobStore`: a blob's key is the
sha256 of its bytes (``<prefix>/<aa>/<bb>/<sha256>``), so several API replicas and Ray
workers sharing one bucket agree on every name without coordination. Writes are put-once:
``If-None-Match: *`` makes the bucket refuse to overwrite an existing key (the first
writer wins, the others learn it exists), and ``x-amz-checksum-sha256`` makes the server
refuse a body that does not hash to the digest, so a torn upload never lands. Every read
is hashed again before its bytes are returned.

``path`` / ``verified_path`` name files of a local read-through cache (a local
:class:`BlobStore` under the replica's data dir) for callers that stream a file, such as
the weights download; a cached file is used only while the object still exists in the
bucket, and is itself checked by the local store's identity-cached hash. The cache holds at
most ``cache_bytes``: a download that goes over drops the least recently used files (a
reader streaming a dropped file keeps its open handle), so a replica's disk stays bounded
however many versions the fleet fetches.
"""

from __future__ import annotations

import base64
import collections
import os
import re
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

from gfm_service.store.blobs import BlobCorrupt, BlobNotFound, BlobRef, BlobStore, sha256_hex, verified
from gfm_service.store.extras import require

__all__ = ["S3BlobStore", "parse_s3_url"]

_PROBE_BYTES = 4096
_SHA_RE = re.compile(r"^[0-9a-f]{64}$")


def parse_s3_url(url: str) -> tuple[str, str]:
    """``s3://bucket/some/prefix`` -> ``("bucket", "some/prefix")`` (prefix may be empty)."""
    parsed = urlparse(url)
    if parsed.scheme != "s3" or not parsed.netloc:
        raise ValueError(f"blob_url: expected s3://bucket[/prefix], got {url!r}")
    return parsed.netloc, parsed.path.strip("/")


class S3BlobStore:
    """S3 backend of the blob store interface (see the module docstring)."""

    def __init__(self, url: str, cache_dir: Path, endpoint_url: str | None = None,
                 region: str | None = None, cache_bytes: int = 2 << 30) -> None:
        boto3 = require("boto3", "GFM_BLOB_URL=s3://...")
        from botocore.config import Config  # botocore ships with boto3

        self.bucket, self.prefix = parse_s3_url(url)
        self.endpoint_url = endpoint_url
        config = Config(connect_timeout=5, read_timeout=60, retries={"max_attempts": 5, "mode": "standard"},
                        # custom endpoints (MinIO, Ceph, moto) rarely resolve virtual-host bucket names
                        s3={"addressing_style": "path"} if endpoint_url else None)
        self._s3 = boto3.session.Session().client("s3", endpoint_url=endpoint_url, region_name=region, config=config)
        self._errors = (self._s3.exceptions.ClientError, require("botocore.exceptions", "GFM_BLOB_URL").BotoCoreError)
        self._cache = BlobStore(cache_dir)
        self.cache_bytes = cache_bytes
        self._lru_lock = threading.Lock()
        self._lru = self._cached_files()  # digest -> size, least recently used first
        self._lru_bytes = sum(self._lru.values())
        try:
            self._s3.head_bucket(Bucket=self.bucket)
        except self._errors as e:
            raise RuntimeError(f"blob store: bucket {self.bucket!r} is not reachable"
                               f"{' at ' + endpoint_url if endpoint_url else ''}: {e}") from e

    def _key(self, sha256: str) -> str:
        self._cache.path(sha256)  # rejects anything but a lowercase hex digest
        name = f"{sha256[:2]}/{sha256[2:4]}/{sha256}"
        return f"{self.prefix}/{name}" if self.prefix else name

    @staticmethod
    def _status(error: Exception) -> int:
        return int(getattr(error, "response", {}).get("ResponseMetadata", {}).get("HTTPStatusCode", 0))

    def _upload(self, data: bytes, *, once: bool) -> BlobRef:
        digest = sha256_hex(data)
        extra = {"IfNoneMatch": "*"} if once else {}
        try:
            self._s3.put_object(Bucket=self.bucket, Key=self._key(digest), Body=data,
                                ChecksumSHA256=base64.b64encode(bytes.fromhex(digest)).decode(), **extra)
        except self._s3.exceptions.ClientError as e:
            # 412: the key exists (put-once); 409: a concurrent put of the same key is in flight
            if not (once and self._status(e) in (409, 412)):
                raise
        return BlobRef(digest, len(data))

    def put(self, data: bytes) -> BlobRef:
        """Store ``data`` under its digest unless that key exists (never overwrites)."""
        return self._upload(data, once=True)

    def restore(self, data: bytes) -> BlobRef:
        """Write ``data`` under its digest even over an existing (damaged) object."""
        return self._upload(data, once=False)

    def get(self, sha256: str) -> bytes:
        """The blob's bytes, hashed and checked against ``sha256`` (every read)."""
        try:
            data = self._s3.get_object(Bucket=self.bucket, Key=self._key(sha256))["Body"].read()
        except self._s3.exceptions.NoSuchKey:
            raise BlobNotFound(sha256) from None
        return verified(sha256, data)

    def get_verified(self, sha256: str) -> bytes:
        """Same as :meth:`get`: every S3 read is verified."""
        return self.get(sha256)

    def exists(self, sha256: str) -> bool:
        try:
            self._s3.head_object(Bucket=self.bucket, Key=self._key(sha256))
            return True
        except self._s3.exceptions.ClientError as e:
            if self._status(e) == 404:
                return False
            raise

    def path(self, sha256: str) -> Path:
        """The blob's file in the local read-through cache (whether or not it is cached)."""
        return self._cache.path(sha256)

    def verified_path(self, sha256: str) -> Path:
        """A local file with the blob's verified bytes (downloaded into the cache on a miss)."""
        if not self.exists(sha256):
            self._forget(sha256)
            raise BlobNotFound(sha256)
        try:
            path = self._cache.verified_path(sha256)
        except (BlobNotFound, BlobCorrupt):
            self._cache.restore(self.get(sha256))
            path = self._cache.verified_path(sha256)
        self._used(sha256, path.stat().st_size)
        return path

    def _cached_files(self) -> collections.OrderedDict[str, int]:
        """The cache's files as left by an earlier run, oldest first by modification time."""
        found = []
        for digest in self._cache.digests():
            try:
                st = self._cache.path(digest).stat()
            except FileNotFoundError:
                continue
            found.append((st.st_mtime_ns, digest, st.st_size))
        return collections.OrderedDict((d, size) for _, d, size in sorted(found))

    def _used(self, sha256: str, size: int) -> None:
        """Mark ``sha256`` most recently used; drop the least recently used others over the bound."""
        with self._lru_lock:
            self._lru_bytes += size - self._lru.pop(sha256, 0)
            self._lru[sha256] = size
            while self._lru_bytes > self.cache_bytes and len(self._lru) > 1:
                digest, dropped = self._lru.popitem(last=False)
                self._cache.delete(digest)
                self._lru_bytes -= dropped

    def delete(self, sha256: str) -> None:
        """Remove an unreferenced blob (and its cached copy)."""
        self._s3.delete_object(Bucket=self.bucket, Key=self._key(sha256))
        self._forget(sha256)

    def _forget(self, sha256: str) -> None:
        """Drop the cached copy of ``sha256`` and its share of the cache's bound."""
        self._cache.delete(sha256)
        with self._lru_lock:
            self._lru_bytes -= self._lru.pop(sha256, 0)

    def inventory(self) -> Iterator[tuple[str, int]]:
        """Every blob under the prefix as ``(digest, bytes)`` (paginated listing; probes are not blobs)."""
        root = f"{self.prefix}/" if self.prefix else ""
        for page in self._s3.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=root):
            for obj in page.get("Contents", ()):
                parts = obj["Key"][len(root):].split("/")
                if len(parts) == 3 and _SHA_RE.match(parts[2]) and parts[:2] == [parts[2][:2], parts[2][2:4]]:
                    yield parts[2], int(obj["Size"])

    def digests(self) -> Iterator[str]:
        return (sha for sha, _ in self.inventory())

    def writable(self) -> bool:
        """Whether a write lands now: a 4 KiB probe object is put and deleted."""
        key = f"{self.prefix}/.probe/{uuid.uuid4().hex}".lstrip("/")
        try:
            self._s3.put_object(Bucket=self.bucket, Key=key, Body=os.urandom(_PROBE_BYTES))
            self._s3.delete_object(Bucket=self.bucket, Key=key)
            return True
        except self._errors:
            return False
