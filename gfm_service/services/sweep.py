"""The blob garbage collector. :func:`sweep` deletes the blobs that no row has used for the
grace period (``Settings.blob_grace_s``), from local disk or from S3, and this replica's ONNX
exports of deleted weights; :class:`Sweeper` runs the retention policy
(:mod:`gfm_service.services.retention`) and then it, in the background every
``blob_sweep_interval_s`` on one replica at a time (the ``blob-sweep`` lease). No request path
deletes a blob.

A pass first *adopts* the blobs the store holds that the ``blobs`` table does not know (stored
before the table existed), touched now, so they too are deleted one grace period later unless
something uses them. Then, in batches, each in one write transaction: pick blobs that no
reference names and nobody touched since ``now - grace``, delete their bytes, delete their rows,
commit. Deleting the bytes while holding the write lock is what makes writers safe: a writer's
assertion (:meth:`~gfm_service.store.DataStore.put_blobs`) waits for the lock, so it either
comes first (the sweep then finds the blob touched and keeps it) or after the bytes are gone
(the writer's put then stores them again). A batch that fails half-way rolls back its rows;
the blobs whose bytes it deleted are unreferenced, and a writer that wants them again writes
them again. Two sweeps at once (an expired lease) would only repeat work.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from gfm_service.services.retention import RetentionPolicy, RetentionReport, apply_retention
from gfm_service.settings import Settings
from gfm_service.store import DataStore
from gfm_service.store.repositories import BlobRepository, LeaseRepository

__all__ = ["LEASE", "SweepPass", "SweepReport", "Sweeper", "sweep"]

log = logging.getLogger("gfm_service.sweep")

LEASE = "blob-sweep"
BATCH = 32
"""Blobs deleted per write transaction: bounds how long the sweep holds the write lock (one S3
delete each)."""


@dataclass(frozen=True)
class SweepReport:
    adopted: int  # blobs found in the store that the table did not know
    deleted: int


@dataclass(frozen=True)
class SweepPass:
    """What one background pass did: the retention policy's deletions, then the blob sweep."""

    retention: RetentionReport
    blobs: SweepReport


def _drop_exports(exports_dir: Path, digests: list[str]) -> None:
    """Remove the ONNX exports of deleted weights (named ``<sha256>-...onnx``, models/onnx_runtime.py):
    one listing of the folder, however many blobs went (most are frames, with no export)."""
    gone = set(digests)
    if not gone:
        return
    for path in exports_dir.glob("*-*.onnx"):
        if path.name.split("-", 1)[0] in gone:
            path.unlink(missing_ok=True)


def sweep(store: DataStore, grace_s: float, now: float | None = None,
          exports_dir: Path | None = None) -> SweepReport:
    """One pass (see the module docstring); ``now`` is the sweep's clock (default: the time),
    ``exports_dir`` where this replica caches ONNX exports (None: none to clean)."""
    now = time.time() if now is None else now
    repo = BlobRepository(store.db)
    stored = list(store.blobs.inventory())
    with store.db.transaction() as conn:
        adopted = repo.adopt(conn, stored, now)
    deleted = 0
    while True:
        with store.db.transaction() as conn:
            batch = repo.expired(conn, now - grace_s, BATCH)
            for sha in batch:
                store.blobs.delete(sha)
            repo.forget(conn, batch)
        if exports_dir is not None:
            _drop_exports(exports_dir, batch)
        deleted += len(batch)
        if len(batch) < BATCH:
            break
    if adopted or deleted:
        log.info("blob sweep", extra={"adopted": adopted, "deleted": deleted, "grace_s": grace_s})
    return SweepReport(adopted=adopted, deleted=deleted)


class Sweeper:
    """Runs :func:`sweep` every ``blob_sweep_interval_s`` (0: never) while this replica holds the
    sweep lease; the lease lasts two intervals and is renewed by every pass, so when its replica
    stops another takes over within two intervals."""

    def __init__(self, store: DataStore, settings: Settings, exports_dir: Path | None = None) -> None:
        self.store = store
        self.interval_s = settings.blob_sweep_interval_s
        self.grace_s = settings.blob_grace_s
        self.policy = RetentionPolicy.from_settings(settings)
        self.exports_dir = exports_dir
        self.holder = uuid.uuid4().hex
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self.interval_s > 0 and self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="gfm-blob-sweep", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout)
            self._thread = None
            try:
                with self.store.db.transaction() as conn:
                    LeaseRepository(self.store.db).release(conn, LEASE, self.holder)
            except self.store.db.errors:  # the database is gone: the lease expires by itself
                log.warning("blob sweep lease not released", exc_info=True)

    def run_once(self) -> SweepPass | None:
        """A pass (retention, then the blob sweep) if this replica holds (or now takes) the lease;
        None when another replica does."""
        with self.store.db.transaction() as conn:
            ours = LeaseRepository(self.store.db).acquire(conn, LEASE, self.holder, max(2 * self.interval_s, 60.0),
                                                          time.time())
        if not ours:
            return None
        retention = apply_retention(self.store, self.policy)
        return SweepPass(retention=retention, blobs=sweep(self.store, self.grace_s, exports_dir=self.exports_dir))

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.run_once()
            except Exception:  # noqa: BLE001 - a failed pass (store down) is retried next interval
                log.exception("blob sweep failed")
