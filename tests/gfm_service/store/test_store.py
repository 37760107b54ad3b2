"""Persistence: atomic content-addressed blobs, WAL database, registry numbering and pointers
(the registry on both backends)."""

from __future__ import annotations

import pytest

from gfm_service.errors import Conflict, NotFound
from gfm_service.schemas.cameras import CameraCreate
from gfm_service.services.cameras import CameraService
from gfm_service.schemas.models import Provenance
from gfm_service.services.registry import ModelRegistry, NewVersion
from gfm_service.store import BlobNotFound, DataStore, sha256_hex
from backends import BOTH
from service_support import make_settings

CAMERA = {"intrinsics": {"fx": 100.0, "fy": 90.0, "cx": 63.5, "cy": 31.5, "width": 128, "height": 64},
          "camera_height": 1.5}


def test_blob_put_get_idempotent_and_no_temp_left(tmp_path):
    store = DataStore.open(tmp_path)
    ref = store.blobs.put(b"hello")
    assert ref.sha256 == sha256_hex(b"hello") and ref.size == 5
    assert store.blobs.put(b"hello") == ref
    assert store.blobs.get(ref.sha256) == b"hello"
    assert not [p for p in (tmp_path / "blobs").rglob(".tmp-*")]
    with pytest.raises(BlobNotFound):
        store.blobs.get("0" * 64)
    with pytest.raises(ValueError):
        store.blobs.path("../../etc/passwd")


def test_database_is_wal(tmp_path):
    store = DataStore.open(tmp_path)
    assert store.db.query_one("PRAGMA journal_mode")[0] == "wal"


def _version(registry: ModelRegistry, payload: bytes, status: str = "accepted", camera: str | None = None):  # noqa: ANN202
    return registry.register(payload, NewVersion(source="import", status=status, config={}, provenance=Provenance(),
                                                 camera_id=camera))


@BOTH
def test_versions_monotonic_and_pointer_stack(tmp_path, backend):
    store = DataStore.from_settings(make_settings(tmp_path, backend))
    reg = ModelRegistry(store)
    base = reg.register(b"base", NewVersion(source="base", status="accepted", config={}, provenance=Provenance()))
    CameraService(store.db).put("c", CameraCreate.model_validate(CAMERA))
    v2, v3 = _version(reg, b"two"), _version(reg, b"three")
    assert (base.id, v2.id, v3.id) == (1, 2, 3)
    assert reg.production("c").is_default and reg.production_version("c") == base.id
    reg.promote("c", v2.id)
    reg.promote("c", v3.id)
    assert reg.production_version("c") == v3.id
    assert reg.rollback("c").version == v2.id
    assert reg.rollback("c").version == base.id
    with pytest.raises(Conflict):
        reg.rollback("c")
    history = [e.action for e in reg.production("c").history]
    assert history == ["promote", "promote", "rollback", "rollback"]


@BOTH
def test_only_accepted_can_be_promoted_and_status_is_one_way(tmp_path, backend):
    store = DataStore.from_settings(make_settings(tmp_path, backend))
    reg = ModelRegistry(store)
    cand = _version(reg, b"cand", status="candidate")
    with pytest.raises(Conflict):
        reg.promote("c", cand.id)
    assert reg.set_status(cand.id, "rejected").status == "rejected"
    with pytest.raises(Conflict):
        reg.set_status(cand.id, "accepted")
    with pytest.raises(NotFound):
        reg.get(99)
