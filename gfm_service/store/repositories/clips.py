"""The ``clips`` table: immutable uploads and stream snapshots (each clip's frame blobs are
its references in ``blob_refs``, written with the row)."""

from __future__ import annotations

from typing import Any

from gfm_service.store.db import Connection, Row, dumps
from gfm_service.store.repositories.base import Repository
from gfm_service.store.repositories.blobs import add_refs

__all__ = ["ClipRepository"]


class ClipRepository(Repository):
    def insert(self, conn: Connection, camera_id: str, *, sha256: str, size: int, moving_triplets: int, width: int,
               height: int, frames: list[str], poses: list[Any] | None, timestamps: list[Any] | None,
               created: float) -> int:
        """Insert a clip of the frame blobs ``frames`` (digests, in order, asserted by the caller
        before it stored them) and its references to them; returns its id."""
        cur = conn.execute(
            "INSERT INTO clips (camera_id, sha256, size, n_frames, moving_triplets, width, height, frames, poses,"
            " timestamps, created) VALUES (?,?,?,?,?,?,?,?,?,?,?) RETURNING id",
            (camera_id, sha256, size, len(frames), moving_triplets, width, height, dumps(frames),
             None if poses is None else dumps(poses), None if timestamps is None else dumps(timestamps), created),
        )
        clip_id = int(cur.fetchone()[0])
        add_refs(conn, "clip", clip_id, frames, created)
        return clip_id

    def get(self, clip_id: int) -> Row | None:
        """The clip's row (``frames``, ``poses``, ``timestamps`` as JSON text), or None."""
        return self.db.query_one("SELECT * FROM clips WHERE id = ?", (clip_id,))
