"""The worker's job loop run in-process (the runner normally starts it as a subprocess):
gate rejection keeps the candidate as rejected and never promotes it, NaN candidates are
rejected, cancellation is honoured."""

from __future__ import annotations

import math

import pytest
import torch
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.schemas.adaptations import JobState
from gfm_service.services import jobs as job_states
from adaptation import training
from gfm_service.worker.process import run_job
from service_support import RELAXED_GATE, make_settings, zip_bytes



def _setup(tmp_path, synthetic_clip, backend=None, **settings_overrides):  # noqa: ANN001, ANN202
    settings = make_settings(tmp_path, backend, batch_size=1, **settings_overrides)
    client = TestClient(create_app(settings, start_runner=False))
    client.__enter__()
    assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
    clip = client.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                       data={"camera_id": "cam"}).json()["clip"]["id"]
    return settings, client, clip


def _run(settings, client, body):  # noqa: ANN001, ANN202
    job = client.post("/v1/adaptations", json=body).json()
    job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
    assert job_id == job["id"]
    return job_id, run_job(settings, job_id, token)


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgres-s3", marks=pytest.mark.slow)], indirect=True)
def test_rejected_candidate_is_kept_and_never_promoted(tmp_path, synthetic_clip, backend):
    # one step cannot make the held-out photometric error 90 % lower: the gate must reject
    settings, client, clip = _setup(tmp_path, synthetic_clip, backend, gate_margin=0.9)
    try:
        job_id, state = _run(settings, client, {"camera_id": "cam", "clip_ids": [clip], "steps": 1, "promote": True})
        assert state is JobState.rejected
        job = client.get(f"/v1/adaptations/{job_id}").json()
        assert job["state"] == "rejected" and job["gate"]["passed"] is False and job["error"]
        version = client.get(f"/v1/models/{job['version_id']}").json()
        assert version["status"] == "rejected" and version["gate"]["reasons"]
        assert client.get("/v1/cameras/cam/production").json()["is_default"]
        r = client.put("/v1/cameras/cam/production", json={"version": version["id"]})
        assert r.status_code == 409 and r.json()["error"]["code"] == "version_not_accepted"
    finally:
        client.__exit__(None, None, None)


def test_nan_candidate_rejected_without_a_version(tmp_path, synthetic_clip, monkeypatch):
    settings, client, clip = _setup(tmp_path, synthetic_clip, **RELAXED_GATE)
    real_step = training.adaptation_step

    def poisoned_step(model, *args, **kwargs):  # noqa: ANN001, ANN202
        result = real_step(model, *args, **kwargs)
        with torch.no_grad():
            next(model.parameters()).fill_(math.nan)
        return result

    monkeypatch.setattr(training, "adaptation_step", poisoned_step)  # fault injection
    try:
        n_versions = client.get("/v1/models").json()["count"]
        job_id, state = _run(settings, client, {"camera_id": "cam", "clip_ids": [clip], "steps": 1, "promote": True})
        assert state is JobState.rejected
        job = client.get(f"/v1/adaptations/{job_id}").json()
        assert "non-finite weights" in job["error"] and job["version_id"] is None
        assert job["gate"]["metrics"]["nonfinite_tensors"] >= 1
        assert client.get("/v1/models").json()["count"] == n_versions
    finally:
        client.__exit__(None, None, None)


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgres-s3", marks=pytest.mark.slow)], indirect=True)
def test_cancel_is_honoured(tmp_path, synthetic_clip, backend):
    """(Estimated and learned poses: tests/gfm_service/worker/test_one_loop.py.)"""
    settings, client, clip = _setup(tmp_path, synthetic_clip, backend, **RELAXED_GATE)
    try:
        job = client.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 5}).json()
        job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
        client.post(f"/v1/adaptations/{job_id}/cancel")
        assert run_job(settings, job_id, token) is JobState.cancelled
        assert client.get(f"/v1/adaptations/{job_id}").json()["state"] == "cancelled"
    finally:
        client.__exit__(None, None, None)


def test_settings_reject_model_size_off_the_stride():
    with pytest.raises(ValueError):
        make_settings(None, model_width=100)  # type: ignore[arg-type]
