"""Adaptation jobs without the runner: submission checks, the queue limit (429), cancel,
re-run rules and SSE on a finished job (restart recovery: test_service_leases.py)."""

from __future__ import annotations

import pytest
import torch
from fastapi.testclient import TestClient

from service_support import assert_error, make_settings, zip_bytes
from gfm_service.app import create_app
from gfm_service.worker.process import with_gamma_range
from models.config import GfMConfig
from models.gfm import GfM


@pytest.fixture(scope="module")
def clip_id(app_client, camera, synthetic_clip) -> int:
    r = app_client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                        data={"camera_id": camera})
    assert r.status_code == 201, r.text
    return r.json()["clip"]["id"]


def test_submit_validation(app_client, camera, clip_id):
    assert_error(app_client.post("/v1/adaptations", json={"camera_id": "ghost", "clip_ids": [clip_id]}), 404,
                 "camera_not_found")
    assert_error(app_client.post("/v1/adaptations", json={"camera_id": camera, "clip_ids": [999]}), 404, "clip_not_found")
    assert_error(app_client.post("/v1/adaptations", json={"camera_id": camera, "clip_ids": []}), 422, "validation_error")
    assert_error(app_client.post("/v1/adaptations", json={"camera_id": camera, "clip_ids": [clip_id],
                                                          "base_version": 999}), 404, "version_not_found")
    assert_error(app_client.post("/v1/adaptations", json={"camera_id": camera, "clip_ids": [clip_id],
                                                          "steps": 10 ** 6}), 422, "too_many_steps")
    assert_error(app_client.get("/v1/adaptations/999"), 404, "job_not_found")
    assert_error(app_client.get("/v1/adaptations/999/events"), 404, "job_not_found")


def test_queue_limit_cancel_and_retry(app_client, camera, clip_id):
    body = {"camera_id": camera, "clip_ids": [clip_id], "steps": 2}
    first = app_client.post("/v1/adaptations", json=body)
    assert first.status_code == 202 and first.json()["state"] == "queued"
    assert first.json()["spec"]["pose_mode"] == "given" and first.json()["spec"]["base_version"] == 1
    second = app_client.post("/v1/adaptations", json=body)
    assert second.status_code == 202
    assert_error(app_client.post("/v1/adaptations", json=body), 429, "queue_full")  # fixture limit: 2
    assert_error(app_client.post(f"/v1/adaptations/{first.json()['id']}/retry"), 409, "job_not_retryable")
    cancelled = app_client.post(f"/v1/adaptations/{first.json()['id']}/cancel")
    assert cancelled.json()["state"] == "cancelled"
    assert_error(app_client.post(f"/v1/adaptations/{first.json()['id']}/cancel"), 409, "job_finished")
    rerun = app_client.post(f"/v1/adaptations/{first.json()['id']}/retry")
    assert rerun.status_code == 202 and rerun.json()["retry_of"] == first.json()["id"]
    assert rerun.json()["spec"] == first.json()["spec"]
    events = app_client.get(f"/v1/adaptations/{first.json()['id']}/events")
    assert events.headers["content-type"].startswith("text/event-stream")
    assert "event: end" in events.text and '"state":"cancelled"' in events.text
    for job in (second.json()["id"], rerun.json()["id"]):
        app_client.post(f"/v1/adaptations/{job}/cancel")


def test_rerun_by_posting_a_job_that_references_it(app_client, camera, clip_id):
    job = app_client.post("/v1/adaptations", json={"camera_id": camera, "clip_ids": [clip_id], "steps": 2}).json()
    app_client.post(f"/v1/adaptations/{job['id']}/cancel")
    assert_error(app_client.post("/v1/adaptations", json={"retry_of": job["id"], "camera_id": camera}), 422,
                 "validation_error")
    rerun = app_client.post("/v1/adaptations", json={"retry_of": job["id"]})
    assert rerun.status_code == 202 and rerun.json()["retry_of"] == job["id"]
    app_client.post(f"/v1/adaptations/{rerun.json()['id']}/cancel")


def test_camera_gamma_range_becomes_the_adapted_range():
    torch.manual_seed(0)
    model = GfM(GfMConfig(height=64, width=128)).eval()
    assert with_gamma_range(model, None, None) is model
    ranged = with_gamma_range(model, -0.5, 2.0).eval()
    assert (ranged.config.gamma_min, ranged.config.gamma_max) == (-0.5, 2.0)
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        torch.testing.assert_close(ranged(x).sigmoid[0], model(x).sigmoid[0])  # same weights
