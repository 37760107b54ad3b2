"""The Ray runner on a real local Ray head: jobs of several cameras run as Ray tasks through
the same worker entry point and finish; cancellation reaches a running task; a Ray worker
killed mid-job leaves the job interrupted and retryable; the head has token authentication on,
and a replica without its token is refused."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from live_server import LiveServer
from service_support import RELAXED_GATE, make_settings, zip_bytes

pytestmark = pytest.mark.slow



@pytest.fixture()
def ray_app(tmp_path, synthetic_clip, ray_head, backend):  # noqa: ANN001, ANN201
    settings = make_settings(tmp_path, backend, runner="ray", ray_address=ray_head.address, ray_max_jobs=2,
                             batch_size=1, progress_every_s=0.1, job_lease_s=5.0, ray_cancel_grace_s=2.0,
                             max_queue_length=8, **RELAXED_GATE)
    with TestClient(create_app(settings)) as c:
        clips = {}
        for cam in ("a", "b"):
            assert c.put(f"/v1/cameras/{cam}", json=synthetic_clip.camera_body()).status_code == 201
            r = c.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                       data={"camera_id": cam})
            clips[cam] = r.json()["clip"]["id"]
        c.clips = clips  # type: ignore[attr-defined]
        yield c


def _submit(c, cam: str, steps: int) -> int:  # noqa: ANN001
    r = c.post("/v1/adaptations", json={"camera_id": cam, "clip_ids": [c.clips[cam]], "steps": steps})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _wait(c, job_id: int, until, timeout: float = 240.0) -> dict:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = c.get(f"/v1/adaptations/{job_id}").json()
        if until(job):
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} never got there: {job}")


def _finished(job: dict) -> bool:
    return job["state"] not in ("queued", "running")


def _ray_task_pids() -> list[int]:
    """Ray workers name themselves after the task they run (``ray::run_on_ray``)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(b"ray::run_on_ray"):
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


@pytest.mark.parametrize("backend", ["postgres-s3"], indirect=True)
def test_jobs_of_several_cameras_run_as_ray_tasks(ray_app):
    ids = [_submit(ray_app, cam, 2) for cam in ("a", "b", "a")]
    jobs = [_wait(ray_app, j, _finished) for j in ids]
    assert [j["state"] for j in jobs] == ["succeeded"] * 3, [j["error"] for j in jobs]
    versions = [ray_app.get(f"/v1/models/{j['version_id']}").json() for j in jobs]
    assert [v["camera_id"] for v in versions] == ["a", "b", "a"] and all(v["status"] == "accepted" for v in versions)


@pytest.mark.parametrize("backend", ["postgres-s3"], indirect=True)
def test_cancel_reaches_the_task_and_a_lost_worker_interrupts_the_job(ray_app):
    job = _submit(ray_app, "a", 20_000)
    _wait(ray_app, job, lambda j: j["state"] == "running" and j["step"] > 0)
    assert ray_app.post(f"/v1/adaptations/{job}/cancel").status_code == 200
    assert _wait(ray_app, job, _finished)["state"] == "cancelled"

    job = _submit(ray_app, "b", 20_000)
    _wait(ray_app, job, lambda j: j["state"] == "running" and j["step"] > 0)
    pids = _ray_task_pids()
    assert pids, "no Ray worker runs the task"
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    lost = _wait(ray_app, job, _finished)
    assert lost["state"] == "interrupted" and "lost" in lost["error"], lost
    assert ray_app.post(f"/v1/adaptations/{job}/retry").status_code == 202


def test_a_replica_without_the_clusters_token_is_refused(tmp_path, ray_head):
    """The head runs with token authentication: a replica started without the token (none in
    its environment, none in ``~/.ray``) does not join, and says why; one with the token file
    in its environment joins, and the token itself appears in neither one's log."""
    env = {"GFM_RUNNER": "ray", "GFM_RAY_ADDRESS": ray_head.address, "HOME": str(tmp_path)}
    refused = LiveServer(tmp_path / "refused", env, unset=("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"))
    with pytest.raises(RuntimeError, match="server exited") as exc:
        refused.start(timeout=180)
    assert "cannot join the Ray cluster" in str(exc.value) and "RAY_AUTH_TOKEN_PATH" in str(exc.value), str(exc.value)
    token = ray_head.token_path.read_text().strip()
    joined = LiveServer(tmp_path / "joined", env).start(timeout=180)  # RAY_AUTH_TOKEN_PATH from the fixture
    try:
        assert httpx.get(f"{joined.url}/readyz", timeout=30).status_code == 200
    finally:
        joined.stop()
    assert token not in refused.log() and token not in joined.log()
