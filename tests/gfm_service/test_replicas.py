"""Two API replicas on one PostgreSQL and one bucket (in-process apps, separate data dirs):
what one writes the other serves at once, including a promotion, and a job one replica
claimed with a lease that expired is recovered by the other."""

from __future__ import annotations

import hashlib
import time

import pytest
import torch
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.schemas.models import Provenance
from gfm_service.services import jobs as job_states
from gfm_service.services.weights import checkpoint_to_bytes, load_weights
from service_support import make_settings, png, zip_bytes


@pytest.mark.parametrize("backend", ["postgres-s3"], indirect=True)
def test_two_replicas_share_cameras_clips_versions_and_pointers(tmp_path, synthetic_clip, backend):
    shared = backend.overrides(tmp_path / "a")
    a_settings = make_settings(tmp_path / "a", **shared)
    b_settings = make_settings(tmp_path / "b", **shared)
    with TestClient(create_app(a_settings, start_runner=False)) as a, \
         TestClient(create_app(b_settings, start_runner=False)) as b:
        assert a.get("/v1/models").json()["data"] == b.get("/v1/models").json()["data"]  # one base version
        assert b.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        clip = a.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                      data={"camera_id": "cam"})
        assert clip.status_code == 201, clip.text
        assert b.get(f"/v1/clips/{clip.json()['clip']['id']}").json()["n_frames"] == len(synthetic_clip.images)

        model = load_weights(a.get("/v1/models/1/weights").content).model
        with torch.no_grad():
            next(model.parameters()).add_(0.01)
        data = checkpoint_to_bytes(model, Provenance(trained=True, note="replica test"))
        new = a.post("/v1/models", files={"weights": ("m", data)}, data={"camera_id": "cam"}).json()
        r = b.get(f"/v1/models/{new['id']}/weights")  # B never saw these bytes: fetched from the bucket, verified
        assert r.status_code == 200 and hashlib.sha256(r.content).hexdigest() == new["sha256"]

        def served_by_b() -> int:
            out = b.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[0]))},
                         data={"camera_id": "cam", "outputs": "valid"})
            assert out.status_code == 200, out.text
            return out.json()["model_version"]

        assert served_by_b() == 1
        assert a.put("/v1/cameras/cam/production", json={"version": new["id"]}).status_code == 200
        assert served_by_b() == new["id"]  # B reads the pointer per request: no stale window
        assert b.put("/v1/cameras/cam/production", json={"rollback": True}).json()["version"] == 1
        assert a.get("/v1/cameras/cam").json()["production_version"] == 1

        job = a.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip.json()["clip"]["id"]],
                                              "steps": 2}).json()
        claimed = job_states.claim_next(a.app.state.ctx.store.db, lease_s=0.05)  # A's runner, then A goes quiet
        assert claimed is not None and claimed[0] == job["id"]
        time.sleep(0.1)
        assert job_states.recover_expired(b.app.state.ctx.store.db) == [job["id"]]
        assert a.get(f"/v1/adaptations/{job['id']}").json()["state"] == "interrupted"
