"""The stream buffer: ``stream_frames`` (the rolling per-camera buffer) and ``stream_state``
(frames that arrived since the camera's last snapshot). A buffered frame references its blob in
``blob_refs`` from its insert to its eviction."""

from __future__ import annotations

from typing import Any

from gfm_service.store.db import Connection, Row, dumps
from gfm_service.store.repositories.base import Repository
from gfm_service.store.repositories.blobs import add_refs, drop_refs

__all__ = ["StreamRepository"]


class StreamRepository(Repository):
    def append(self, conn: Connection, camera_id: str, *, timestamp: float | None, pose: list[Any] | None,
               sha256: str, width: int, height: int, created: float) -> int:
        """Buffer one frame (its blob ``sha256`` asserted by the caller before it stored the
        bytes), reference its blob, and count it as arrived since the last snapshot; returns its id."""
        cur = conn.execute(
            "INSERT INTO stream_frames (camera_id, timestamp, pose, sha256, width, height, created)"
            " VALUES (?,?,?,?,?,?,?) RETURNING id",
            (camera_id, timestamp, None if pose is None else dumps(pose), sha256, width, height, created),
        )
        frame_id = int(cur.fetchone()[0])
        add_refs(conn, "frame", frame_id, [sha256], created)
        conn.execute(
            "INSERT INTO stream_state (camera_id, arrived_since_snapshot) VALUES (?, 1) ON CONFLICT(camera_id)"
            " DO UPDATE SET arrived_since_snapshot = stream_state.arrived_since_snapshot + 1",
            (camera_id,),
        )
        return frame_id

    def evict(self, conn: Connection, camera_id: str, keep: int, now: float) -> list[int]:
        """Delete all but the newest ``keep`` frames of the camera and their blob references
        (the blobs' grace period starts ``now``); returns the deleted frames' ids."""
        old = [int(r["id"]) for r in conn.execute(
            "SELECT id FROM stream_frames WHERE camera_id = ? AND id NOT IN"
            " (SELECT id FROM stream_frames WHERE camera_id = ? ORDER BY id DESC LIMIT ?)",
            (camera_id, camera_id, keep),
        ).fetchall()]
        for frame_id in old:
            conn.execute("DELETE FROM stream_frames WHERE id = ?", (frame_id,))
        drop_refs(conn, "frame", old, now)
        return old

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

    def arrived_since_snapshot(self, camera_id: str) -> int:
        """Frames the camera received since its last snapshot (0 when it never streamed)."""
        row = self.db.query_one("SELECT arrived_since_snapshot FROM stream_state WHERE camera_id = ?", (camera_id,))
        return 0 if row is None else int(row["arrived_since_snapshot"])
