"""The ``leases`` table: a named lease held by one holder until it expires (background duties
that one replica at a time should run, such as the blob sweep)."""

from __future__ import annotations

from gfm_service.store.db import Connection
from gfm_service.store.repositories.base import Repository

__all__ = ["LeaseRepository"]


class LeaseRepository(Repository):
    def acquire(self, conn: Connection, name: str, holder: str, ttl_s: float, now: float) -> bool:
        """Take or renew lease ``name`` for ``holder`` until ``now + ttl_s``; False while another
        holder's lease has not expired. Inside the caller's write transaction (the write lock
        makes the read and the write one step across replicas)."""
        row = conn.execute("SELECT holder, expires_at FROM leases WHERE name = ?", (name,)).fetchone()
        if row is None:
            conn.execute("INSERT INTO leases (name, holder, expires_at) VALUES (?, ?, ?)", (name, holder, now + ttl_s))
            return True
        if row["holder"] != holder and row["expires_at"] >= now:
            return False
        conn.execute("UPDATE leases SET holder = ?, expires_at = ? WHERE name = ?", (holder, now + ttl_s, name))
        return True

    def release(self, conn: Connection, name: str, holder: str) -> None:
        """Give lease ``name`` up if ``holder`` holds it (a stopping replica: another may take it at once)."""
        conn.execute("DELETE FROM leases WHERE name = ? AND holder = ?", (name, holder))
