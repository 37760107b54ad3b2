"""The stream buffer: ``stream_frames`` (the rolling per-camera buffer) and ``stream_state``
(frames that arrived since the camera's last snapshot)."""

from __future__ import annotations

from typing import Any

from gfm_service.store.db import Connection, Row, dumps
from gfm_service.store.repositories.base import Repository

__all__ = ["StreamRepository"]


class StreamRepository(Repository):
    def append(self, conn: Connection, camera_id: str, *, timestamp: float | None, pose: list[Any] | None,
               sha256: str, width: int, height: int, created: float) -> int:
        """Buffer one frame and count it as arrived since the last snapshot; returns its id."""
        cur = conn.execute(
            "INSERT INTO stream_frames (camera_id, timestamp, pose, sha256, width, height, created)"
            " VALUES (?,?,?,?,?,?,?) RETURNING id",
            (camera_id, timestamp, None if pose is None else dumps(pose), sha256, width, height, created),
        )
        frame_id = int(cur.fetchone()[0])
        conn.execute(
            "INSERT INTO stream_state (camera_id, arrived_since_snapshot) VALUES (?, 1) ON CONFLICT(camera_id)"
            " DO UPDATE SET arrived_since_snapshot = stream_state.arrived_since_snapshot + 1",
            (camera_id,),
        )
        return frame_id

    def evict(self, conn: Connection, camera_id: str, keep: int) -> list[str]:
        """Delete all but the newest ``keep`` frames of the camera; returns the deleted frames' digests."""
        old = conn.execute(
            "SELECT id, sha256 FROM stream_frames WHERE camera_id = ? AND id NOT IN"
            " (SELECT id FROM stream_frames WHERE camera_id = ? ORDER BY id DESC LIMIT ?)",
            (camera_id, camera_id, keep),
        ).fetchall()
        for r in old:
            conn.execute("DELETE FROM stream_frames WHERE id = ?", (r["id"],))
        return [r["sha256"] for r in old]

    def length(self, conn: Connection, camera_id: str) -> int:
        """How many frames the camera's buffer holds, inside the caller's transaction."""
        return int(conn.execute("SELECT COUNT(*) FROM stream_frames WHERE camera_id = ?", (camera_id,)).fetchone()[0])

    def reset_arrivals(self, conn: Connection, camera_id: str) -> None:
        """Zero the camera's frames-since-snapshot count (it was just snapshotted)."""
        conn.execute("UPDATE stream_state SET arrived_since_snapshot = 0 WHERE camera_id = ?", (camera_id,))

    def frame(self, frame_id: int) -> Row | None:
        """A buffered frame's row, or None once evicted."""
        return self.db.query_one("SELECT * FROM stream_frames WHERE id = ?", (frame_id,))

    def frames(self, camera_id: str) -> list[Row]:
        """The camera's buffered frames, oldest first."""
        return self.db.query("SELECT * FROM stream_frames WHERE camera_id = ? ORDER BY id", (camera_id,))

    def holds_blob(self, sha256: str) -> bool:
        """Whether any buffered frame (of any camera) is the blob ``sha256``."""
        return self.db.query_one("SELECT 1 FROM stream_frames WHERE sha256 = ? LIMIT 1", (sha256,)) is not None

    def arrived_since_snapshot(self, camera_id: str) -> int:
        """Frames the camera received since its last snapshot (0 when it never streamed)."""
        row = self.db.query_one("SELECT arrived_since_snapshot FROM stream_state WHERE camera_id = ?", (camera_id,))
        return 0 if row is None else int(row["arrived_since_snapshot"])
