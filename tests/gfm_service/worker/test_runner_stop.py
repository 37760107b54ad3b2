"""The local runner and a real worker process: a job the worker finished is not then "lost"
by the runner's heartbeat while the worker exits (it used to log "job no longer ours;
stopping its worker" and terminate it, exit -15, after every success)."""

from __future__ import annotations

import logging
import time

import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from service_support import RELAXED_GATE, make_settings, zip_bytes

pytestmark = pytest.mark.slow



def test_a_finished_job_is_not_stopped_by_the_heartbeat(tmp_path, synthetic_clip, caplog):
    # a 1 s lease: a heartbeat every 0.25 s, so one falls while the worker exits
    settings = make_settings(tmp_path, batch_size=1, job_lease_s=1.0, progress_every_s=0.1, **RELAXED_GATE)
    with caplog.at_level(logging.INFO, logger="gfm_service.runner"), TestClient(create_app(settings)) as c:
        assert c.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        clip = c.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                      data={"camera_id": "cam"}).json()["clip"]["id"]
        job = c.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 1}).json()["id"]
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not any(r.msg in ("worker exited", "worker died")
                                                      for r in caplog.records):
            time.sleep(0.1)
        assert c.get(f"/v1/adaptations/{job}").json()["state"] == "succeeded"
    runner = [(r.msg, getattr(r, "code", None)) for r in caplog.records if r.name == "gfm_service.runner"]
    assert ("worker exited", 0) in runner, runner
    assert not any(msg == "job no longer ours; stopping its worker" for msg, _ in runner), runner
