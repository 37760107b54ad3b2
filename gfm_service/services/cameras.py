"""Camera records: create/replace, read, list."""

from __future__ import annotations

import re
import time

from pydantic import ValidationError

from gfm_service.errors import BadInput, Conflict, NotFound
from gfm_service.schemas.cameras import CAMERA_ID_PATTERN, CameraCreate, CameraPublic
from gfm_service.services.online import online_status
from gfm_service.store import Database, loads
from gfm_service.store.db import Row
from gfm_service.store.repositories import CameraRepository, StreamRepository

__all__ = ["CameraService", "validate_camera_id"]

_ID_RE = re.compile(CAMERA_ID_PATTERN)


def validate_camera_id(camera_id: str) -> str:
    """Return ``camera_id`` if it is a safe name, else raise :class:`BadInput`."""
    if not _ID_RE.fullmatch(camera_id):
        raise BadInput(
            f"camera_id: {camera_id!r} must match {CAMERA_ID_PATTERN} (letters, digits, '_', '.', '-')",
            code="invalid_camera_id",
        )
    return camera_id


class CameraService:
    def __init__(self, db: Database) -> None:
        self.db = db
        self.repo = CameraRepository(db)
        self.stream_repo = StreamRepository(db)

    def put(self, camera_id: str, spec: CameraCreate) -> tuple[CameraPublic, bool]:
        """Create or replace a camera; returns the record and whether it was created."""
        validate_camera_id(camera_id)
        now = time.time()
        with self.db.transaction() as conn:
            created = self.repo.put(conn, camera_id, spec.model_dump(), now)
        return self.get(camera_id), created

    def spec(self, camera_id: str) -> CameraCreate:
        text = self.repo.spec(camera_id)
        if text is None:
            raise NotFound(f"camera {camera_id!r} does not exist", code="camera_not_found")
        return _stored_spec(camera_id, text)

    def get(self, camera_id: str) -> CameraPublic:
        row = self.repo.get(camera_id)
        if row is None:
            raise NotFound(f"camera {camera_id!r} does not exist", code="camera_not_found")
        return self._public(row)

    def list(self) -> list[CameraPublic]:
        return [self._public(r) for r in self.repo.list()]

    def _public(self, row: Row) -> CameraPublic:
        spec = _stored_spec(row["id"], row["spec"])
        online = online_status(self.db, row["id"], spec.online_adaptation_every,
                               self.stream_repo.arrived_since_snapshot(row["id"]))
        return CameraPublic(
            id=row["id"],
            intrinsics=spec.intrinsics,
            camera_height=spec.camera_height,
            mounting=spec.mounting,
            normal_ref=spec.mounting.reference_normal(),
            gamma_min=spec.gamma_min,
            gamma_max=spec.gamma_max,
            online_adaptation_every=spec.online_adaptation_every,
            static_mask=spec.static_mask,
            online=online,
            production_version=row["version_id"],
            created=row["created"],
            updated=row["updated"],
        )


def _stored_spec(camera_id: str, text: str) -> CameraCreate:
    """A stored camera, re-validated: one stored before today's bounds (e.g. a camera height
    of 1e308) is refused with 409 until it is PUT again, instead of failing later inside
    inference."""
    try:
        return CameraCreate.model_validate(loads(text))
    except ValidationError as e:
        msg = "; ".join(f"{'.'.join(map(str, err['loc']))}: {err['msg']}" for err in e.errors())
        raise Conflict(f"camera {camera_id!r} was stored with values outside today's bounds ({msg}); "
                       "PUT the camera again", code="camera_invalid") from None
