"""Listing and deleting clips (admin): a clip a queued job still needs is 409 ``clip_in_use``;
once deleted it is gone from the list and the API, and its frames' blobs, which nothing else
uses, are taken by the next sweep after the grace period (on both engines)."""

from __future__ import annotations

import json

from fastapi.testclient import TestClient

from gfm_service.services.sweep import sweep
from gfm_service.store.repositories import BlobRepository
from service_support import assert_error, zip_bytes


def test_a_clip_is_listed_refused_while_needed_then_deleted_and_swept(app_client: TestClient, camera: str,
                                                                       synthetic_clip) -> None:  # noqa: ANN001
    images = [img[:, ::-1].copy() for img in synthetic_clip.images]  # bytes no other test's clip shares
    r = app_client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(images, synthetic_clip.poses))},
                        data={"camera_id": camera})
    assert r.status_code == 201, r.text
    clip = r.json()["clip"]
    listed = app_client.get("/v1/clips", params={"camera_id": camera}).json()
    assert clip in listed["data"] and listed["count"] == len(listed["data"])
    assert app_client.get("/v1/clips", params={"camera_id": "no-such-camera"}).json()["count"] == 0

    job = app_client.post("/v1/adaptations", json={"camera_id": camera, "clip_ids": [clip["id"]], "steps": 2})
    assert job.status_code == 202, job.text  # no runner here: it stays queued
    body = assert_error(app_client.delete(f"/v1/clips/{clip['id']}"), 409, "clip_in_use")
    assert str(job.json()["id"]) in body["message"]
    assert app_client.post(f"/v1/adaptations/{job.json()['id']}/cancel").status_code == 200

    store = app_client.app.state.ctx.store
    own = set(json.loads(store.db.query_one("SELECT frames FROM clips WHERE id = ?", (clip["id"],))["frames"]))
    assert app_client.delete(f"/v1/clips/{clip['id']}").status_code == 204
    assert_error(app_client.get(f"/v1/clips/{clip['id']}"), 404, "clip_not_found")
    assert_error(app_client.delete(f"/v1/clips/{clip['id']}"), 404, "clip_not_found")
    assert clip not in app_client.get("/v1/clips").json()["data"]

    assert own <= set(store.blobs.digests())  # deleting the row deletes no file: the sweep does
    sweep(store, grace_s=0.0)  # the grace period has passed: the clip's frames, used by nothing else, go
    left = set(store.blobs.digests())
    assert not own & left
    refs = BlobRepository(store.db)
    assert all(refs.referenced(sha) for sha in left)  # nothing that a row still uses was taken
