"""Storage use, read from ``blobs`` and ``blob_refs`` and the tables that own references (no
listing of the blob store: ``GET /v1/storage`` costs a few aggregate queries)."""

from __future__ import annotations

from gfm_service.store.db import Row
from gfm_service.store.repositories.base import Repository

__all__ = ["StorageRepository"]

# each reference with the camera of the row that holds it (base and imported versions: NULL)
_OWNED = """
    SELECT DISTINCT r.kind, r.sha256, COALESCE(f.camera_id, c.camera_id, v.camera_id) AS camera_id
    FROM blob_refs r
    LEFT JOIN stream_frames f ON r.kind = 'frame' AND f.id = r.owner_id
    LEFT JOIN clips c ON r.kind = 'clip' AND c.id = r.owner_id
    LEFT JOIN model_versions v ON r.kind = 'version' AND v.id = r.owner_id
"""


class StorageRepository(Repository):
    def totals(self) -> Row:
        """``blobs``, ``bytes`` (sized blobs) and ``unsized`` (stored before sizes were recorded)."""
        row = self.db.query_one("SELECT COUNT(*) AS blobs, COALESCE(SUM(size), 0) AS bytes,"
                                " COALESCE(SUM(CASE WHEN size IS NULL THEN 1 ELSE 0 END), 0) AS unsized FROM blobs")
        assert row is not None
        return row

    def unreferenced(self) -> Row:
        """``blobs`` and ``bytes`` that no row uses (the sweep takes them after the grace period)."""
        row = self.db.query_one("SELECT COUNT(*) AS blobs, COALESCE(SUM(size), 0) AS bytes FROM blobs b WHERE NOT"
                                " EXISTS (SELECT 1 FROM blob_refs r WHERE r.sha256 = b.sha256)")
        assert row is not None
        return row

    def by_kind_and_camera(self) -> list[Row]:
        """``kind, camera_id, blobs, bytes``: distinct blobs each kind of row uses, per camera."""
        return self.db.query(f"SELECT t.kind, t.camera_id, COUNT(*) AS blobs, COALESCE(SUM(b.size), 0) AS bytes"
                             f" FROM ({_OWNED}) t JOIN blobs b ON b.sha256 = t.sha256 GROUP BY t.kind, t.camera_id")

    def by_camera(self) -> list[Row]:
        """``camera_id, blobs, bytes``: distinct blobs per camera, whatever kinds of row use them."""
        return self.db.query(f"SELECT t.camera_id, COUNT(*) AS blobs, COALESCE(SUM(b.size), 0) AS bytes FROM"
                             f" (SELECT DISTINCT o.sha256, o.camera_id FROM ({_OWNED}) o) t"
                             " JOIN blobs b ON b.sha256 = t.sha256 GROUP BY t.camera_id")

    def by_kind(self) -> list[Row]:
        """``kind, blobs, bytes``: distinct blobs each kind of row uses, over all cameras."""
        return self.db.query("SELECT t.kind, COUNT(*) AS blobs, COALESCE(SUM(b.size), 0) AS bytes FROM"
                             " (SELECT DISTINCT kind, sha256 FROM blob_refs) t JOIN blobs b ON b.sha256 = t.sha256"
                             " GROUP BY t.kind")

    def rows(self) -> list[Row]:
        """``kind, camera_id, rows``: buffered frames, clips and live versions per camera."""
        return self.db.query(
            "SELECT 'frame' AS kind, camera_id, COUNT(*) AS n FROM stream_frames GROUP BY camera_id"
            " UNION ALL SELECT 'clip', camera_id, COUNT(*) FROM clips GROUP BY camera_id"
            " UNION ALL SELECT 'version', camera_id, COUNT(*) FROM model_versions WHERE deleted = 0 GROUP BY camera_id")
