"""Whether the store takes writes, for ``/readyz``: probed at most once per
``ready_probe_interval_s`` and answered from the last probe in between. ``/readyz`` is
unauthenticated and polled by every load balancer and orchestrator; each probe writes and
fsyncs 4 KiB to the database and to the blob store, so a probe per call would let anyone grow
the WAL and wear the disk."""

from __future__ import annotations

import threading
import time

from gfm_service.store import DataStore

__all__ = ["WriteProbe"]


class WriteProbe:
    def __init__(self, store: DataStore, interval_s: float) -> None:
        self.store = store
        self.interval_s = interval_s
        self._lock = threading.Lock()  # concurrent calls wait for the one probe in flight
        self._at: float | None = None
        self._writable = False

    def writable(self) -> bool:
        """The last probe's answer if it is younger than the interval, else a new probe's."""
        with self._lock:
            now = time.monotonic()
            if self._at is None or now - self._at >= self.interval_s:
                self._writable = self.store.db.writable() and self.store.blobs.writable()
                self._at = now
            return self._writable
