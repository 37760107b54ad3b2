"""Job leases, heartbeats, expiry recovery and the worker's one-transaction completion
(``complete_job``), on both backends (SQLite + local blobs, PostgreSQL + S3), without the runner."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.schemas.adaptations import JobState
from gfm_service.services import jobs as job_states
from gfm_service.schemas.models import GateReport, Provenance
from gfm_service.services.registry import NewVersion
from service_support import make_settings, zip_bytes


@pytest.fixture()
def ctx(tmp_path, synthetic_clip, backend):
    with TestClient(create_app(make_settings(tmp_path, backend, max_queue_length=8), start_runner=False)) as c:
        c.put("/v1/cameras/cam", json=synthetic_clip.camera_body())
        clip = c.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                      data={"camera_id": "cam"}).json()["clip"]["id"]
        c.clip_id = clip  # type: ignore[attr-defined]
        yield c


def _submit(c) -> int:  # noqa: ANN001
    r = c.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [c.clip_id], "steps": 2})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _lease(db, job_id: int) -> float:  # noqa: ANN001
    return float(db.query_one("SELECT lease_expires_at FROM jobs WHERE id = ?", (job_id,))["lease_expires_at"])


def test_claim_heartbeat_progress_renew_the_lease(ctx):
    db = ctx.app.state.ctx.store.db
    job = _submit(ctx)
    job_id, token = job_states.claim_next(db, lease_s=5.0)
    assert job_id == job
    first = _lease(db, job_id)
    assert first == pytest.approx(time.time() + 5.0, abs=1.0)
    time.sleep(0.05)
    assert job_states.heartbeat(db, job_id, token)
    assert _lease(db, job_id) > first
    renewed = _lease(db, job_id)
    time.sleep(0.05)
    assert job_states.report_progress(db, job_id, token, 1, {"loss": 1.0}, 2.0, 0.5)
    assert _lease(db, job_id) > renewed
    assert not job_states.heartbeat(db, job_id, "not-the-token")


def test_recovery_touches_only_expired_leases(ctx):
    db = ctx.app.state.ctx.store.db
    live, dead, queued = _submit(ctx), _submit(ctx), _submit(ctx)
    claimed = {}
    for _ in range(2):
        job_id, token = job_states.claim_next(db, lease_s=60.0)
        claimed[job_id] = token
    # the second job's server died 2 minutes ago: its lease ran out
    with db.transaction() as conn:
        conn.execute("UPDATE jobs SET lease_expires_at = ? WHERE id = ?", (time.time() - 120, dead))
    assert job_states.recover_expired(db) == [dead]
    states = {j: ctx.get(f"/v1/adaptations/{j}").json()["state"] for j in (live, dead, queued)}
    assert states == {live: "running", dead: "interrupted", queued: "queued"}
    # the dead job's old worker can write nothing any more; the live one still can
    assert not job_states.heartbeat(db, dead, claimed[dead])
    assert not job_states.report_progress(db, dead, claimed[dead], 1, {}, 1.0, None)
    assert job_states.heartbeat(db, live, claimed[live])


def test_restart_keeps_a_live_job_and_recovers_an_expired_one(tmp_path, synthetic_clip, backend):
    settings = make_settings(tmp_path, backend)
    with TestClient(create_app(settings, start_runner=False)) as c:
        c.put("/v1/cameras/cam", json=synthetic_clip.camera_body())
        clip = c.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images))},
                      data={"camera_id": "cam"}).json()["clip"]["id"]
        ids = [c.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 2}).json()["id"]
               for _ in range(3)]
        db = c.app.state.ctx.store.db
        job_states.claim_next(db, lease_s=600.0)  # ids[0]: another live server's job
        job_states.claim_next(db, lease_s=0.01)  # ids[1]: its server is gone
        time.sleep(0.05)
    with TestClient(create_app(settings, start_runner=False)) as c:
        states = [c.get(f"/v1/adaptations/{j}").json() for j in ids]
        assert [s["state"] for s in states] == ["running", "interrupted", "queued"]
        assert "lease expired" in states[1]["error"]
        rerun = c.post(f"/v1/adaptations/{ids[1]}/retry")
        assert rerun.status_code == 202 and rerun.json()["state"] == "queued"


def _version(c, camera_id: str = "cam") -> tuple[bytes, NewVersion]:  # noqa: ANN001
    reg = c.app.state.ctx.registry
    base = reg.default_version()
    data = reg.store.blobs.get(base.sha256)
    return data, NewVersion(source="adaptation", status="candidate", config=base.config, provenance=Provenance(trained=True),
                            parent_id=base.id, camera_id=camera_id, clip_ids=(c.clip_id,), gate=GateReport(passed=True))


def test_complete_job_registers_promotes_and_finishes_in_one_go(ctx):
    store = ctx.app.state.ctx.store
    job = _submit(ctx)
    job_id, token = job_states.claim_next(store.db)
    weights, meta = _version(ctx)
    vid = job_states.complete_job(store, job_id, token, weights=weights, new_version=meta, status="accepted",
                                  promote=True, state=JobState.succeeded, gate=GateReport(passed=True), error=None)
    assert vid is not None
    j = ctx.get(f"/v1/adaptations/{job}").json()
    assert (j["state"], j["version_id"], j["gate"]["passed"]) == ("succeeded", vid, True)
    v = ctx.get(f"/v1/models/{vid}").json()
    assert (v["status"], v["job_id"], v["camera_id"]) == ("accepted", job, "cam")
    assert ctx.get("/v1/cameras/cam/production").json()["version"] == vid


def test_complete_job_rejected_version_is_not_promoted(ctx):
    store = ctx.app.state.ctx.store
    _submit(ctx)
    job_id, token = job_states.claim_next(store.db)
    weights, meta = _version(ctx)
    vid = job_states.complete_job(store, job_id, token, weights=weights, new_version=meta, status="rejected",
                                  promote=False, state=JobState.rejected, gate=GateReport(passed=False), error="worse")
    assert ctx.get(f"/v1/models/{vid}").json()["status"] == "rejected"
    assert ctx.get("/v1/cameras/cam/production").json()["is_default"] is True
    with pytest.raises(ValueError):
        job_states.complete_job(store, job_id, token, weights=weights, new_version=meta, status="rejected",
                                promote=True, state=JobState.rejected, gate=None, error=None)


def test_complete_job_of_a_job_no_longer_ours_registers_nothing(ctx):
    store = ctx.app.state.ctx.store
    job = _submit(ctx)
    job_id, token = job_states.claim_next(store.db, lease_s=0.01)
    time.sleep(0.05)
    assert job_states.recover_expired(store.db) == [job]  # another server recovered it meanwhile
    n_versions = len(ctx.get("/v1/models").json()["data"])
    weights, meta = _version(ctx)
    vid = job_states.complete_job(store, job_id, token, weights=weights, new_version=meta, status="accepted",
                                  promote=True, state=JobState.succeeded, gate=GateReport(passed=True), error=None)
    assert vid is None
    assert len(ctx.get("/v1/models").json()["data"]) == n_versions
    assert ctx.get("/v1/cameras/cam/production").json()["is_default"] is True
    assert ctx.get(f"/v1/adaptations/{job}").json()["state"] == "interrupted"


def test_complete_job_without_a_version(ctx):
    store = ctx.app.state.ctx.store
    job = _submit(ctx)
    job_id, token = job_states.claim_next(store.db)
    assert job_states.complete_job(store, job_id, token, weights=None, new_version=None, status="rejected",
                                   promote=False, state=JobState.rejected, gate=GateReport(passed=False, metrics={"nonfinite_tensors": 1.0}),
                                   error="non-finite weights") is None
    assert ctx.get(f"/v1/adaptations/{job}").json()["state"] == "rejected"


def test_a_job_its_worker_finished_is_no_reason_to_stop_the_worker(ctx):
    """After the worker's final write the runner's heartbeat no longer renews the job; that is
    the worker exiting, not a lost job (``finished_under``), unlike a job recovered or re-claimed
    meanwhile."""
    store = ctx.app.state.ctx.store
    _submit(ctx)
    job_id, token = job_states.claim_next(store.db)
    assert not job_states.finished_under(store.db, job_id, token)  # running
    job_states.complete_job(store, job_id, token, weights=None, new_version=None, status="rejected", promote=False,
                            state=JobState.succeeded, gate=None, error=None)
    assert not job_states.heartbeat(store.db, job_id, token)
    assert job_states.finished_under(store.db, job_id, token)
    assert not job_states.finished_under(store.db, job_id, "another-token")

    recovered = _submit(ctx)
    job_id, token = job_states.claim_next(store.db, lease_s=0.01)
    time.sleep(0.05)
    assert job_states.recover_expired(store.db) == [recovered]
    assert not job_states.heartbeat(store.db, job_id, token) and not job_states.finished_under(store.db, job_id, token)
