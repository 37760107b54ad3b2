"""Stream frames (rolling buffer, inline inference, online cadence) and the ops endpoints."""

from __future__ import annotations

from fastapi.testclient import TestClient

from service_support import assert_error, make_settings, png
from gfm_service.schemas.models import GateReport
from gfm_service.app import create_app


def test_stream_buffer_is_bounded_and_cadence_starts_a_job(tmp_path, synthetic_clip, backend):
    settings = make_settings(tmp_path, backend, stream_buffer_size=5)
    with TestClient(create_app(settings, start_runner=False)) as c:
        body = {**synthetic_clip.camera_body(), "online_adaptation_every": 6}
        assert c.put("/v1/cameras/cam", json=body).status_code == 201
        jobs = []
        for i, img in enumerate(synthetic_clip.images):
            r = c.post("/v1/cameras/cam/frames", files={"image": ("f", png(img))},
                       data={"timestamp": str(0.1 * i), "infer": "true" if i == 0 else "false"})
            assert r.status_code == 201, r.text
            out = r.json()
            assert out["buffered"] == min(i + 1, 5)
            if i == 0:
                assert out["inference"]["model_version"] == 1
            jobs.append(out["job_id"])
        started = [j for j in jobs if j is not None]
        assert len(started) == 1  # due after 6 frames; no second job while it is queued
        job = c.get(f"/v1/adaptations/{started[0]}").json()
        assert job["spec"]["source"] == "stream" and job["spec"]["promote"] is True
        snapshot = c.get(f"/v1/clips/{job['spec']['clip_ids'][0]}").json()
        assert snapshot["n_frames"] == 5
        assert c.get("/v1/cameras/cam/frames").json()["count"] == 5
        assert_error(c.post("/v1/cameras/cam/frames", files={"image": ("f", png(synthetic_clip.images[0][:32]))}), 422,
                     "intrinsics_size_mismatch")
        assert_error(c.post("/v1/cameras/ghost/frames", files={"image": ("f", png(synthetic_clip.images[0]))}), 404)


def test_metrics_and_openapi(app_client, camera, synthetic_clip):
    app_client.post("/v1/infer", files={"image": ("f", png(synthetic_clip.images[0]))}, data={"camera_id": camera})
    text = app_client.get("/metrics").text
    for name in ("gfm_http_requests_total", "gfm_http_request_seconds_bucket", "gfm_inference_seconds_count",
                 "gfm_job_queue_depth", "gfm_jobs", "gfm_adaptation_steps_per_second", "gfm_loaded_model_versions"):
        assert name in text, name
    assert 'route="/v1/infer"' in text
    spec = app_client.get("/openapi.json").json()
    assert "/v1/adaptations/{job_id}/events" in spec["paths"] and app_client.get("/docs").status_code == 200


def test_unknown_route_uses_envelope(app_client):
    assert_error(app_client.get("/v1/nothing-here"), 404, "not_found")


def test_without_shipped_weights_readyz_and_responses_say_untrained(tmp_path, synthetic_clip):
    # a registered variant that ships no weights: the service starts on a seeded init and says so
    settings = make_settings(tmp_path / "d", model_variant="gfm-lite-mono-8m-lowpitch")
    with TestClient(create_app(settings, start_runner=False)) as client:
        ready = client.get("/readyz").json()
        assert ready["default_model_trained"] is False and "UNTRAINED" in ready["note"]
        client.put("/v1/cameras/c", json=synthetic_clip.camera_body())
        r = client.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[0]))},
                        data={"camera_id": "c"})
        assert r.status_code == 200 and r.json()["model_trained"] is False


def test_online_cadence_backs_off_after_rejected_stream_jobs(tmp_path, synthetic_clip, backend):
    """Each stream job in a row that the gate rejects doubles the camera's interval (visible
    in its status); an accepted one resets it."""
    from gfm_service.schemas.adaptations import JobState
    from gfm_service.services import jobs as job_states
    from gfm_service.store import DataStore

    settings = make_settings(tmp_path, backend, stream_buffer_size=8)
    with TestClient(create_app(settings, start_runner=False)) as c:
        body = {**synthetic_clip.camera_body(), "online_adaptation_every": 4}
        assert c.put("/v1/cameras/cam", json=body).status_code == 201
        store = DataStore.from_settings(settings)

        def post(n: int) -> list[int]:
            started = []
            for img in synthetic_clip.images[:n]:
                out = c.post("/v1/cameras/cam/frames", files={"image": ("f", png(img))}).json()
                if out["job_id"] is not None:
                    started.append(out["job_id"])
            return started

        def finish(state: JobState) -> None:
            job_id, token = job_states.claim_next(store.db)
            job_states.complete_job(store, job_id, token, weights=None, new_version=None, status="rejected",
                                    promote=False, state=state, gate=GateReport(passed=False, reasons=["gate said no"]), error="gate said no")

        assert len(post(4)) == 1
        finish(JobState.rejected)
        online = c.get("/v1/cameras/cam").json()["online"]
        assert online == {"every": 4, "effective_every": 8, "consecutive_rejections": 1,
                          "frames_since_snapshot": 0, "backed_off": True}
        assert post(7) == []  # 7 < 8 new frames: not due any more
        assert len(post(1)) == 1
        finish(JobState.rejected)
        assert c.get("/v1/cameras/cam").json()["online"]["effective_every"] == 16
        assert post(8) + post(7) == [] and len(post(1)) == 1
        finish(JobState.succeeded)
        online = c.get("/v1/cameras/cam").json()["online"]
        assert online["effective_every"] == 4 and online["consecutive_rejections"] == 0 and not online["backed_off"]


def test_readyz_probes_the_store_at_most_once_per_interval(tmp_path):
    """/readyz is unauthenticated: polling it must not write per call (the probe row's time
    moves once per interval, not per request)."""
    def probe_time(c: TestClient) -> float:
        return c.app.state.ctx.store.db.query_one("SELECT at FROM probe WHERE id = 1")["at"]

    with TestClient(create_app(make_settings(tmp_path / "cached", ready_probe_interval_s=60), start_runner=False)) as c:
        assert c.get("/readyz").json()["store_writable"] is True
        first = probe_time(c)
        for _ in range(20):
            assert c.get("/readyz").json()["ready"] is True
        assert probe_time(c) == first
    with TestClient(create_app(make_settings(tmp_path / "every", ready_probe_interval_s=0), start_runner=False)) as c:
        times = []
        for _ in range(3):
            c.get("/readyz")
            times.append(probe_time(c))
        assert times == sorted(set(times))  # a new probe per call
