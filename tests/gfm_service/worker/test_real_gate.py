"""The service's accept path with the real gate (its default thresholds, no relaxed settings):
KITTI odometry 04 frames 0-40 with their poses, posted as a clip, adapted for 20 steps by the
worker; the gate accepts, the job promotes the version, and inference answers with it. The base is
the synthetic-only file (``models/weights/gfm-effnet-lite0-synthetic.safetensors``): the shipped
default has seen these frames in its real-data phase, so nothing is left there to adapt. Skipped
without the KITTI sample (``../shared/data`` beside the clone, or ``GFM_KITTI_DIR``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from adaptation.data.clips import read_clip
from gfm_service.app import create_app
from gfm_service.schemas.adaptations import JobState
from gfm_service.services import jobs as job_states
from gfm_service.worker.process import run_job
from models.registry import SYNTHETIC_BASE_WEIGHTS
from service_support import camera_body, make_settings, png, zip_bytes

KITTI = Path(os.environ.get("GFM_KITTI_DIR") or Path(__file__).resolve().parents[4] / "shared" / "data"
             / "kitti-odometry-04")
pytestmark = pytest.mark.skipif(not (KITTI / "calib.txt").exists(), reason=f"KITTI odometry 04 not at {KITTI}")


def test_a_real_gate_accepts_kitti_adaptation_and_the_service_serves_it(tmp_path: Path) -> None:
    clip = read_clip(KITTI).frames(0, 41)
    # the checkpoint's own input size and the default gate: nothing relaxed
    settings = make_settings(tmp_path, model_width=None, model_height=None, max_upload_bytes=256 * 1024 * 1024,
                             base_weights=SYNTHETIC_BASE_WEIGHTS)
    with TestClient(create_app(settings, start_runner=False)) as client:
        body = camera_body(clip.K, clip.width, clip.height, clip.camera_height)
        assert client.put("/v1/cameras/kitti", json=body).status_code == 201
        images = [clip.load_image(i) for i in range(len(clip))]
        r = client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(images, clip.poses.tolist()))},
                        data={"camera_id": "kitti"})
        assert r.status_code == 201, r.text
        job = client.post("/v1/adaptations", json={"camera_id": "kitti", "clip_ids": [r.json()["clip"]["id"]],
                                                   "steps": 20, "poses": "given", "promote": True}).json()
        job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
        assert job_id == job["id"]
        assert run_job(settings, job_id, token) is JobState.succeeded
        job = client.get(f"/v1/adaptations/{job_id}").json()
        assert job["gate"]["passed"] and not job["gate"]["reasons"]
        checks = {c["name"]: c for c in job["gate"]["checks"]}
        assert checks["photometric"]["passed"] and checks["canary_gamma"]["passed"]  # measured, not skipped
        production = client.get("/v1/cameras/kitti/production").json()
        assert production["version"] == job["version_id"] and not production["is_default"]
        answer = client.post("/v1/infer", files={"image": ("f.png", png(images[0]))}, data={"camera_id": "kitti"})
        assert answer.status_code == 200 and answer.json()["model_version"] == job["version_id"]
