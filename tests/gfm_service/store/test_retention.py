"""Retention on both engines (SQLite + local blobs, PostgreSQL + S3): the policy deletes the
versions and clips it lets go and nothing that a pointer, its history, an adapter, a job or a
kept version's lineage needs; the sweep then takes their blobs; ``DELETE /v1/models/{id}``
refuses what is kept; ``GET /v1/storage`` adds up to what the store holds."""

from __future__ import annotations

import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backends import BOTH
from gfm_service.app import create_app
from gfm_service.schemas.models import Provenance, VersionStatus
from gfm_service.services.registry import ModelRegistry, NewVersion
from gfm_service.services.retention import DAY_S, RetentionPolicy, apply_retention
from gfm_service.services.sweep import sweep
from gfm_service.store import BlobNotFound, DataStore
from service_support import assert_error, make_settings, png, zip_bytes

pytestmark = BOTH


@pytest.fixture
def client(tmp_path, backend):  # noqa: ANN001, ANN201
    settings = make_settings(tmp_path, backend, blob_grace_s=0.0, blob_sweep_interval_s=0, retain_candidates=2,
                             retain_rejected_days=7.0, retain_clips_days=30.0)
    with TestClient(create_app(settings, start_runner=False)) as c:
        yield c


def _version(registry: ModelRegistry, tag: str, status: VersionStatus, clip_ids: tuple[int, ...] = (),
             **meta: object) -> int:
    return registry.register(f"weights {tag}".encode(), NewVersion(
        source="adaptation", status=status, config={}, provenance=Provenance(), camera_id="cam", clip_ids=clip_ids,
        **meta)).id  # type: ignore[arg-type]


def _clip(client: TestClient, synthetic_clip, flip: int) -> int:  # noqa: ANN001
    images = [np.roll(img, flip, axis=1) for img in synthetic_clip.images]  # bytes of this clip only
    r = client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(images, synthetic_clip.poses))},
                    data={"camera_id": "cam"})
    assert r.status_code == 201, r.text
    return int(r.json()["clip"]["id"])


def _live(store: DataStore) -> set[int]:
    return {int(r[0]) for r in store.db.query("SELECT id FROM model_versions WHERE deleted = 0")}


def _stored(store: DataStore) -> dict[str, int]:
    return dict(store.blobs.inventory())


def _check_store(store: DataStore) -> None:
    """Every referenced blob is there, and (grace 0, just swept) nothing unreferenced is."""
    referenced = {r[0] for r in store.db.query("SELECT DISTINCT sha256 FROM blob_refs")}
    assert referenced == set(_stored(store))


def test_the_policy_deletes_what_it_lets_go_and_keeps_what_is_needed(client, synthetic_clip):
    ctx = client.app.state.ctx
    store, registry = ctx.store, ctx.registry
    assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
    kept_clip, rejected_clip, loose_clip = (_clip(client, synthetic_clip, k) for k in (1, 2, 3))
    once = _version(registry, "once in production", "accepted", (kept_clip,))
    now_in = _version(registry, "in production", "accepted")
    registry.promote("cam", once)
    registry.promote("cam", now_in)  # `once` is only in the history now: a rollback returns to it
    old_rejected = _version(registry, "rejected", "rejected", (rejected_clip,))
    candidates = [_version(registry, f"candidate {i}", "accepted") for i in range(4)]
    full_base = _version(registry, "a full version adapters sit on", "rejected")
    adapter = _version(registry, "an adapter", "accepted", kind="adapter", base_id=full_base)
    queued = client.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [loose_clip], "steps": 2,
                                                  "base_version": candidates[0]})
    assert queued.status_code == 202, queued.text
    policy = RetentionPolicy.from_settings(ctx.settings)

    today = apply_retention(store, policy)  # nothing is old yet: only the unpromoted beyond the newest 2
    # newest first: the adapter and candidate 3 stay; candidate 0 is where a queued job starts
    assert set(today.versions) == {candidates[1], candidates[2]} and today.clips == ()
    soon = apply_retention(store, policy, now=time.time() + 8 * DAY_S)  # the rejected ones' 7 days are over
    assert set(soon.versions) == {old_rejected} and soon.clips == ()  # the full base is kept by its adapter
    assert {once, now_in, full_base, adapter, candidates[0], candidates[3]} <= _live(store)

    assert client.post(f"/v1/adaptations/{queued.json()['id']}/cancel").status_code == 200
    later = apply_retention(store, policy, now=time.time() + 31 * DAY_S)  # the clips' 30 days are over too
    assert set(later.versions) == {candidates[0]}  # no job starts from it any more: the third newest
    assert set(later.clips) == {rejected_clip, loose_clip}  # kept_clip is in a kept version's lineage
    assert_error(client.get(f"/v1/clips/{rejected_clip}"), 404, "clip_not_found")
    assert client.get(f"/v1/clips/{kept_clip}").status_code == 200

    assert sweep(store, grace_s=0.0, now=time.time() + 32 * DAY_S).deleted > 0  # on the policy's clock
    _check_store(store)
    for v in (once, now_in, adapter, full_base, candidates[3]):
        registry.verified_weights(v)  # their bytes are intact
    for v in (old_rejected, *candidates[:3]):
        assert_error(client.get(f"/v1/models/{v}"), 404, "version_not_found")
    assert client.get("/v1/cameras/cam/production").json()["version"] == now_in
    assert client.put("/v1/cameras/cam/production", json={"rollback": True}).json()["version"] == once


def test_a_version_is_deleted_only_when_nothing_keeps_it(client, synthetic_clip):
    ctx = client.app.state.ctx
    store, registry = ctx.store, ctx.registry
    assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
    base = registry.default_version().id
    promoted = _version(registry, "promoted", "accepted")
    registry.promote("cam", promoted)
    full = _version(registry, "full", "accepted")
    adapter = _version(registry, "adapter", "accepted", kind="adapter", base_id=full)
    doomed = _version(registry, "candidate", "accepted")
    sha = registry.get(doomed).sha256

    for version, why in ((base, "default version"), (promoted, "production of cameras ['cam']"),
                         (full, f"base of adapter versions [{adapter}]")):
        assert why in assert_error(client.delete(f"/v1/models/{version}"), 409, "version_in_use")["message"]
    assert client.delete(f"/v1/models/{doomed}").status_code == 204
    assert_error(client.delete(f"/v1/models/{doomed}"), 404, "version_not_found")
    assert doomed not in {v["id"] for v in client.get("/v1/models").json()["data"]}
    assert sha in _stored(store)  # the delete removes no file: the sweep does
    sweep(store, grace_s=0.0)
    with pytest.raises(BlobNotFound):
        store.blobs.get(sha)
    assert client.delete(f"/v1/models/{adapter}").status_code == 204
    assert client.delete(f"/v1/models/{full}").status_code == 204  # nothing sits on it any more
    sweep(store, grace_s=0.0)
    _check_store(store)


def test_storage_use_adds_up_to_what_the_store_holds(client, synthetic_clip):
    ctx = client.app.state.ctx
    store, registry = ctx.store, ctx.registry
    assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
    clip = _clip(client, synthetic_clip, 5)
    frame = client.post("/v1/cameras/cam/frames", files={"image": ("f.png", png(synthetic_clip.images[0][::-1]))})
    assert frame.status_code == 201, frame.text
    _version(registry, "a candidate", "accepted", (clip,))
    orphan = b"bytes no row uses"
    store.blobs.put(orphan)  # no row knows it: adopted by the next pass, deleted by the one after

    assert client.post("/v1/storage/sweep").json()["blobs_adopted"] == 1
    use = client.get("/v1/storage").json()
    stored = _stored(store)
    assert use["total"] == {"blobs": len(stored), "bytes": sum(stored.values())} and use["unsized_blobs"] == 0
    assert use["unreferenced"] == {"blobs": 1, "bytes": len(orphan)}
    cam = next(c for c in use["cameras"] if c["camera_id"] == "cam")
    assert (cam["clips"]["rows"], cam["frames"]["rows"], cam["versions"]["rows"]) == (1, 1, 1)
    assert cam["clips"]["blobs"] == len(synthetic_clip.images) and cam["frames"]["blobs"] == 1
    assert cam["versions"]["bytes"] == len(b"weights a candidate")
    base = next(c for c in use["cameras"] if c["camera_id"] is None)
    assert base["versions"]["rows"] == 1 and base["versions"]["bytes"] == stored[registry.default_version().sha256]
    assert sum(c["total"]["bytes"] for c in use["cameras"]) + len(orphan) == use["total"]["bytes"]
    assert use["versions"]["rows"] == 2 and use["clips"]["bytes"] == cam["clips"]["bytes"]
    assert use["retention"]["candidates"] == 2

    with store.db.transaction() as conn:  # as if stored before sizes were recorded (migration 5)
        conn.execute("UPDATE blobs SET size = NULL WHERE sha256 IN (SELECT sha256 FROM blob_refs WHERE kind = 'clip')")
    assert client.get("/v1/storage").json()["unsized_blobs"] == len(synthetic_clip.images)
    assert client.post("/v1/storage/sweep").json()["blobs_deleted"] == 1  # the orphan, unused for the grace (0)
    after = client.get("/v1/storage").json()
    stored = _stored(store)
    assert after["unsized_blobs"] == 0 and after["unreferenced"] == {"blobs": 0, "bytes": 0}  # the pass sized them
    assert after["total"] == {"blobs": len(stored), "bytes": sum(stored.values())}
