"""Content-addressed blob store on the local disk.

A blob's name is the sha256 of its bytes; it lives at ``<root>/<aa>/<bb>/<sha256>``. Every
write goes to a temp file *in the destination directory*, is fsynced, renamed over the
final name (atomic on POSIX within one directory) and the directory is fsynced, so a
crash leaves either no blob or the whole blob, never a torn one.

Convention:
    Blobs are immutable. Writing bytes that already exist is a no-op that returns the
    same digest. Only the sweep deletes, a blob no row has used for the grace period
    (:mod:`gfm_service.services.sweep`).
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from models.files import atomic_write_bytes

__all__ = ["Blobs", "BlobStore", "BlobRef", "BlobNotFound", "BlobSwept", "BlobCorrupt", "sha256_hex", "verified"]

_SHA_RE = re.compile(r"^[0-9a-f]{64}$")


class BlobNotFound(KeyError):
    """No blob with this digest."""


class BlobSwept(BlobNotFound):
    """A blob a write asserted was swept before the write's rows committed (the write took
    longer than the grace period): nothing was written; the write can be retried."""


class BlobCorrupt(ValueError):
    """A stored blob whose bytes no longer hash to its name."""

    def __init__(self, sha256: str, actual: str) -> None:
        super().__init__(f"blob {sha256[:12]}... hashes to {actual[:12]}...")
        self.sha256 = sha256
        self.actual = actual


@dataclass(frozen=True)
class BlobRef:
    """A stored blob: its digest and size in bytes."""

    sha256: str
    size: int


class Blobs(Protocol):
    """The blob store interface. :class:`BlobStore` is the local-disk backend;
    :class:`~gfm_service.store.s3_blobs.S3BlobStore` puts S3-compatible object storage behind
    the same calls (``path`` then names a file of its local read-through cache)."""

    def put(self, data: bytes) -> BlobRef:
        """Store atomically, return the digest (idempotent)."""

    def get(self, sha256: str) -> bytes:
        """The bytes, or :class:`BlobNotFound`."""

    def path(self, sha256: str) -> Path:
        """A local file holding the blob."""

    def delete(self, sha256: str) -> None:
        """Remove an unreferenced blob (the sweep, under the database's write lock)."""

    def writable(self) -> bool:
        """Whether writes can succeed now (readiness)."""

    def verified_path(self, sha256: str) -> Path:
        """:meth:`path`, after checking the bytes still hash to ``sha256`` (cached per file
        identity); raises :class:`BlobNotFound` or :class:`BlobCorrupt`."""

    def get_verified(self, sha256: str) -> bytes:
        """:meth:`get`, checked against ``sha256``; raises :class:`BlobCorrupt`."""

    def restore(self, data: bytes) -> BlobRef:
        """Store ``data`` even over a damaged blob of the same name."""

    def inventory(self) -> Iterator[tuple[str, int]]:
        """Every stored blob as ``(digest, bytes)`` (the sweep's adoption, audits, counts)."""

    def digests(self) -> Iterator[str]:
        """Every stored blob's digest."""


def sha256_hex(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def verified(sha256: str, data: bytes) -> bytes:
    """``data`` if it hashes to ``sha256``; raises :class:`BlobCorrupt` otherwise (every store's read check)."""
    actual = sha256_hex(data)
    if actual != sha256:
        raise BlobCorrupt(sha256, actual)
    return data


class BlobStore:
    """Local-disk backend of the blob store interface (``put``/``get``/``path``/``delete``)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._verified: dict[str, tuple[int, ...]] = {}  # sha256 -> identity of the file that passed
        self._lock = threading.Lock()

    def path(self, sha256: str) -> Path:
        """Path of a blob (whether or not it exists). Rejects anything but a hex digest."""
        if not _SHA_RE.match(sha256):
            raise ValueError(f"sha256: not a lowercase hex digest: {sha256!r}")
        return self.root / sha256[:2] / sha256[2:4] / sha256

    def put(self, data: bytes) -> BlobRef:
        """Store ``data`` atomically and return its reference (an existing blob of that name
        is kept if it is intact, and replaced if it was damaged)."""
        digest = sha256_hex(data)
        final = self.path(digest)
        if final.exists() and self._intact(final, digest):
            return BlobRef(digest, len(data))
        return self.restore(data)

    def restore(self, data: bytes) -> BlobRef:
        """Write ``data`` under its digest, replacing whatever file has that name."""
        digest = sha256_hex(data)
        final = self.path(digest)
        final.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(final, data, temp_prefix=".tmp-")
        return BlobRef(digest, len(data))

    @staticmethod
    def _identity(st: os.stat_result) -> tuple[int, ...]:
        return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)

    def _intact(self, p: Path, sha256: str) -> bool:
        try:
            self._check(p, sha256)
            return True
        except (BlobCorrupt, BlobNotFound):
            return False

    def _check(self, p: Path, sha256: str) -> None:
        """Hash the file unless this exact file (same inode, size, mtime, ctime) passed before."""
        try:
            st = p.stat()
        except FileNotFoundError:
            raise BlobNotFound(sha256) from None
        ident = self._identity(st)
        with self._lock:
            if self._verified.get(sha256) == ident:
                return
        h = hashlib.sha256()
        try:
            with open(p, "rb") as f:
                while chunk := f.read(1 << 20):
                    h.update(chunk)
        except FileNotFoundError:
            raise BlobNotFound(sha256) from None
        actual = h.hexdigest()
        if actual != sha256:
            raise BlobCorrupt(sha256, actual)
        with self._lock:
            self._verified[sha256] = ident

    def verified_path(self, sha256: str) -> Path:
        """The blob's path once its bytes are checked against ``sha256`` (once per file identity)."""
        p = self.path(sha256)
        self._check(p, sha256)
        return p

    def get_verified(self, sha256: str) -> bytes:
        """The blob's bytes, checked against ``sha256``."""
        return verified(sha256, self.get(sha256))

    def get(self, sha256: str) -> bytes:
        """Bytes of a blob; raises :class:`BlobNotFound`."""
        p = self.path(sha256)
        try:
            return p.read_bytes()
        except FileNotFoundError:
            raise BlobNotFound(sha256) from None

    def delete(self, sha256: str) -> None:
        """Remove a blob if present (callers make sure nothing references it)."""
        self.path(sha256).unlink(missing_ok=True)

    def _files(self) -> Iterator[Path]:
        """The stored blobs' files (temp and probe files are not blobs)."""
        return (p for p in self.root.glob("??/??/*") if _SHA_RE.match(p.name))

    def inventory(self) -> Iterator[tuple[str, int]]:
        """Every stored blob as ``(digest, bytes)``."""
        for p in self._files():
            try:
                yield p.name, p.stat().st_size
            except FileNotFoundError:  # deleted since the listing
                continue

    def digests(self) -> Iterator[str]:
        """Every stored blob's digest (a listing, no stat: the S3 cache stats its files itself)."""
        return (p.name for p in self._files())

    def writable(self) -> bool:
        """Whether a write really lands: 4 KiB written and fsynced to a temp file in the
        store root, then removed (a full disk fails here; creating an empty file would not)."""
        try:
            with tempfile.NamedTemporaryFile(dir=self.root, prefix=".probe-") as f:
                f.write(os.urandom(4096))
                f.flush()
                os.fsync(f.fileno())
                return True
        except OSError:
            return False
