"""One adaptation loop: the service worker and ``gfm adapt`` give the same weights for the
same clip, seed and thread count; clips without poses adapt with estimated poses (and a
PoseNet anchored to them) through the same worker, which reports pose estimation pair by pair
and stops there on cancel."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from adaptation.data.clips import read_clip
from adaptation.keyframes import select_keyframes
from adaptation.synthetic.domains import write_domain_clip
from gfm_service.app import create_app
from gfm_service.schemas.adaptations import JobState
from gfm_service.services import jobs as job_states
from gfm_service.worker.process import run_job
from models.registry import default_weights_path
from service_support import RELAXED_GATE, camera_body, make_settings, zip_bytes



@pytest.fixture(scope="module")
def textured_clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clip on which two-view pose estimation works at a small size (the worn, textured
    road of high-wide-potholes; 256x128, 10 frames)."""
    return write_domain_clip(tmp_path_factory.mktemp("clips") / "potholes", "high-wide-potholes", 10, seed=0,
                             width=256, height=128)


def _client(tmp_path: Path, clip_dir: Path, *, with_poses: bool, **overrides: object):  # noqa: ANN202
    clip = read_clip(clip_dir)
    settings = make_settings(tmp_path, **overrides)
    client = TestClient(create_app(settings, start_runner=False))
    client.__enter__()
    body = camera_body(clip.K, clip.width, clip.height, clip.camera_height,
                       {"pitch_deg": clip.pitch_deg or 0.0, "roll_deg": clip.roll_deg or 0.0})
    assert client.put("/v1/cameras/cam", json=body).status_code == 201
    images = [clip.load_image(i) for i in range(len(clip))]
    poses = clip.poses.tolist() if with_poses else None
    r = client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(images, poses))}, data={"camera_id": "cam"})
    assert r.status_code == 201, r.text
    return settings, client, r.json()["clip"]["id"]


def _run(settings, client, body) -> tuple[int, JobState]:  # noqa: ANN001
    job = client.post("/v1/adaptations", json=body).json()
    job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
    assert job_id == job["id"]
    return job_id, run_job(settings, job_id, token)


@pytest.mark.slow
def test_gfm_adapt_and_the_service_give_the_same_weights(tmp_path: Path, textured_clip: Path) -> None:
    out = tmp_path / "cli.safetensors"
    cmd = [sys.executable, "-m", "gfm_service.cli", "adapt", "--checkpoint", str(default_weights_path()),
           "--clip", str(textured_clip), "--out", str(out), "--steps", "2", "--poses", "given", "--seed", "0",
           "--threads", "1", "-q"]
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)
    assert done.returncode == 0, done.stderr
    cli_digest = json.loads(out.with_suffix(".adapt.json").read_text())["weights_digest"]

    # the checkpoint's own input size (no override), one worker thread, the same seed
    settings, client, clip = _client(tmp_path / "svc", textured_clip, with_poses=True, model_width=None,
                                     model_height=None, seed_adaptation=0, batch_size=2, worker_torch_threads=1)
    try:
        job_id, state = _run(settings, client, {"camera_id": "cam", "clip_ids": [clip], "steps": 2, "poses": "given"})
        job = client.get(f"/v1/adaptations/{job_id}").json()
        assert state in (JobState.succeeded, JobState.rejected), job["error"]
        version = client.get(f"/v1/models/{job['version_id']}").json()
        assert version["provenance"]["weights_digest"] == cli_digest
        assert version["provenance"]["triplets"]["train_triplets"] > 0
    finally:
        client.__exit__(None, None, None)


@pytest.mark.parametrize("mode", ["estimated", pytest.param("learned", marks=pytest.mark.slow)])
def test_clip_without_poses_adapts_with_estimated_poses(tmp_path: Path, textured_clip: Path, mode: str) -> None:
    settings, client, clip = _client(tmp_path, textured_clip, with_poses=False, batch_size=1, **RELAXED_GATE)
    try:
        body = {"camera_id": "cam", "clip_ids": [clip], "steps": 1}
        if mode == "learned":
            body["poses"] = "learned"
        job_id, state = _run(settings, client, body)
        job = client.get(f"/v1/adaptations/{job_id}").json()
        assert state is JobState.succeeded, job["error"]
        assert job["spec"]["pose_mode"] == mode
        version = client.get(f"/v1/models/{job['version_id']}").json()
        triplets = version["provenance"]["triplets"]
        estimation = triplets["clips"][0]["pose_estimation"]
        assert estimation["pairs_ok"] >= 4 and triplets["train_triplets"] >= 1 and triplets["heldout_triplets"] >= 1
        terms = version["provenance"]["final_terms"]
        assert (terms["pose_anchor"] > 0) == (mode == "learned")
        assert np.isfinite(terms["total"])
    finally:
        client.__exit__(None, None, None)


def test_pose_estimation_reports_its_pairs_and_stops_on_cancel(tmp_path: Path,
                                                               tmp_path_factory: pytest.TempPathFactory) -> None:
    long_clip = write_domain_clip(tmp_path_factory.mktemp("clips") / "long", "high-wide-potholes", 40, seed=1,
                                  width=256, height=128)
    settings, client, clip = _client(tmp_path, long_clip, with_poses=False, progress_every_s=0.001, **RELAXED_GATE)
    try:
        job = client.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 50}).json()
        job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
        with ThreadPoolExecutor(1) as pool:
            state = pool.submit(run_job, settings, job_id, token)
            deadline = time.monotonic() + 120
            while not (client.get(f"/v1/adaptations/{job_id}").json()["terms"] or {}).get("pose_pairs_done"):
                assert not state.done() and time.monotonic() < deadline, "no pose-estimation progress was reported"
                time.sleep(0.005)
            assert client.post(f"/v1/adaptations/{job_id}/cancel").status_code == 200
            assert state.result(timeout=120) is JobState.cancelled
        final = client.get(f"/v1/adaptations/{job_id}").json()
        assert final["state"] == "cancelled" and final["step"] == 0  # stopped before training
        c = read_clip(long_clip)
        pairs = len(select_keyframes([c.load_image(i) for i in range(len(c))])) - 1  # between keyframes
        assert final["terms"]["pose_pairs_done"] < final["terms"]["pose_pairs_total"] == pairs  # mid-estimation
    finally:
        client.__exit__(None, None, None)
