"""A camera's static mask in the service: a clip whose bottom quarter is the camera's own bonnet
(the same texture in every frame) is uploaded and adapted on, through the real worker, with the
mask applied from the camera record to the upload's motion check (keyframes) and to the job's
gate (its road region)."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from adaptation.synthetic import render_clip
from gfm_service.app import create_app
from gfm_service.services import jobs as job_states
from gfm_service.worker.process import run_job
from service_support import RELAXED_GATE, H, W, camera_body, make_settings, zip_bytes

BONNET = [[[0.0, 0.75], [1.0, 0.75], [1.0, 1.0], [0.0, 1.0]]]


@pytest.fixture()
def client(tmp_path):  # noqa: ANN001, ANN201
    with TestClient(create_app(make_settings(tmp_path, batch_size=1, **RELAXED_GATE), start_runner=False)) as c:
        yield c


def _with_bonnet(images: list[np.ndarray]) -> list[np.ndarray]:
    h, w = images[0].shape[:2]
    texture = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    rows = (np.arange(h) + 0.5) / h >= 0.75
    return [np.where(rows[:, None, None], texture, img) for img in images]


def _adapt(client: TestClient, camera: str, clip: int) -> dict:
    job = client.post("/v1/adaptations", json={"camera_id": camera, "clip_ids": [clip], "steps": 1, "poses": "given"})
    assert job.status_code == 202, job.text
    job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
    run_job(client.app.state.ctx.settings, job_id, token)
    return client.get(f"/v1/adaptations/{job_id}").json()


def test_the_cameras_static_mask_reaches_the_upload_check_and_the_gate(client):  # noqa: ANN001
    drive = render_clip("kitti-like", 16, seed=0, width=W, height=H)
    frames = zip_bytes(_with_bonnet([f.image for f in drive]), [f.pose.tolist() for f in drive])
    uploads, jobs = {}, {}
    for camera, mask in (("plain", None), ("masked", BONNET)):
        body = {**camera_body(drive[0].K, W, H, float(drive[0].camera_height)), "static_mask": mask}
        assert client.put(f"/v1/cameras/{camera}", json=body).status_code == 201
        up = client.post("/v1/clips", files={"file": ("c", frames)}, data={"camera_id": camera})
        assert up.status_code == 201, up.text
        uploads[camera] = up.json()["clip"]
        jobs[camera] = _adapt(client, camera, uploads[camera]["id"])
        assert jobs[camera]["state"] == "succeeded", jobs[camera]["error"]
    # the bonnet's corners never move: without the mask fewer frames are keyframes
    assert uploads["plain"]["moving_triplets"] < uploads["masked"]["moving_triplets"]
    plain, masked = (jobs[c]["gate"]["metrics"] for c in ("plain", "masked"))
    # the gate's road region leaves the bonnet out
    assert masked["parent_road_points"] < 0.5 * plain["parent_road_points"]
