"""The ``clips`` table: immutable uploads and stream snapshots (each clip's frame blobs are
its references in ``blob_refs``, written with the row)."""

from __future__ import annotations

import json
from typing import Any

from gfm_service.store.db import Connection, Row, dumps
from gfm_service.store.repositories.base import Repository
from gfm_service.store.repositories.blobs import add_refs, drop_refs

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

    def list(self, camera_id: str | None = None) -> list[Row]:
        """Clip rows by id, of one camera when given."""
        return self._filtered("SELECT * FROM clips WHERE 1 = 1", [("camera_id = ?", camera_id)])

    def older_than(self, conn: Connection, cutoff: float) -> list[int]:
        """Ids of the clips created before ``cutoff``, in the caller's transaction."""
        return [int(r[0]) for r in conn.execute("SELECT id FROM clips WHERE created < ? ORDER BY id",
                                                (cutoff,)).fetchall()]

    def needed(self, conn: Connection) -> dict[int, tuple[list[int], list[int]]]:
        """Every clip something still needs -> ``(jobs, versions)`` that need it, read in the caller's
        transaction in one pass: queued or running jobs that list it, and versions not rejected
        whose lineage names it."""
        needs: dict[int, tuple[list[int], list[int]]] = {}
        for r in conn.execute("SELECT id, spec FROM jobs WHERE state IN ('queued', 'running')").fetchall():
            for clip_id in json.loads(r["spec"]).get("clip_ids") or []:
                needs.setdefault(int(clip_id), ([], []))[0].append(int(r["id"]))
        for r in conn.execute(
                "SELECT id, clip_ids FROM model_versions WHERE deleted = 0 AND status != 'rejected'").fetchall():
            for clip_id in json.loads(r["clip_ids"]):
                needs.setdefault(int(clip_id), ([], []))[1].append(int(r["id"]))
        return needs

    def delete(self, conn: Connection, clip_id: int, now: float) -> bool:
        """Delete the clip's row and its blob references (its frames' grace period starts now);
        False when there is no such clip."""
        if conn.execute("DELETE FROM clips WHERE id = ?", (clip_id,)).rowcount != 1:
            return False
        drop_refs(conn, "clip", [clip_id], now)
        return True
