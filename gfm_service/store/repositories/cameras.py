"""The ``cameras`` table."""

from __future__ import annotations

from typing import Any

from gfm_service.store.db import Connection, Row, dumps
from gfm_service.store.repositories.base import Repository

__all__ = ["CameraRepository"]

_WITH_POINTER = "SELECT c.*, p.version_id FROM cameras c LEFT JOIN production p ON p.camera_id = c.id"


class CameraRepository(Repository):
    def put(self, conn: Connection, camera_id: str, spec: dict[str, Any], now: float) -> bool:
        """Insert the camera, or replace its spec (``created`` kept); True when it was inserted."""
        row = conn.execute("SELECT created FROM cameras WHERE id = ?", (camera_id,)).fetchone()
        if row is None:
            conn.execute("INSERT INTO cameras (id, spec, created, updated) VALUES (?, ?, ?, ?)",
                         (camera_id, dumps(spec), now, now))
        else:
            conn.execute("UPDATE cameras SET spec = ?, updated = ? WHERE id = ?", (dumps(spec), now, camera_id))
        return row is None

    def exists(self, camera_id: str) -> bool:
        """Whether the camera is registered."""
        return self.db.query_one("SELECT 1 FROM cameras WHERE id = ?", (camera_id,)) is not None

    def spec(self, camera_id: str) -> str | None:
        """The camera's stored spec (JSON text), or None when it does not exist."""
        row = self.db.query_one("SELECT spec FROM cameras WHERE id = ?", (camera_id,))
        return None if row is None else str(row["spec"])

    def get(self, camera_id: str) -> Row | None:
        """The camera's row with its production ``version_id`` (NULL without a pointer), or None."""
        return self.db.query_one(_WITH_POINTER + " WHERE c.id = ?", (camera_id,))

    def list(self) -> list[Row]:
        """Every camera's row as :meth:`get` gives it, by id."""
        return self.db.query(_WITH_POINTER + " ORDER BY c.id")
