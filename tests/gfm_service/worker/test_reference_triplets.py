"""The gate's reference triplets in the service: each adapted version records its held-out
triplets with the poses the gate scored them with, and the next job of the camera has its
candidate scored on them again (gfm_service/worker/reference.py), through the real worker."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.services import jobs as job_states
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService
from gfm_service.services.registry import ModelRegistry
from gfm_service.worker.process import run_job
from gfm_service.worker.reference import reference_triplets
from service_support import RELAXED_GATE, make_settings, zip_bytes


@pytest.fixture()
def service(tmp_path, synthetic_clip):  # noqa: ANN001, ANN201
    settings = make_settings(tmp_path, batch_size=1, **RELAXED_GATE)
    with TestClient(create_app(settings, start_runner=False)) as client:
        assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        clip = client.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                           data={"camera_id": "cam"}).json()["clip"]["id"]
        yield settings, client, clip


def _job(settings, client, clip: int, body: dict | None = None) -> dict:  # noqa: ANN001
    body = body or {"camera_id": "cam", "clip_ids": [clip], "steps": 2, "promote": True}
    job = client.post("/v1/adaptations", json=body)
    job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
    assert job_id == job.json()["id"]
    run_job(settings, job_id, token)
    return client.get(f"/v1/adaptations/{job_id}").json()


def test_the_next_job_is_gated_on_the_held_out_triplets_of_the_last(service, synthetic_clip):  # noqa: ANN001
    settings, client, clip = service
    first = _job(settings, client, clip)
    assert first["state"] == "succeeded", first["error"]
    check = {c["name"]: c for c in first["gate"]["checks"]}["reference_photometric"]
    assert check["passed"] and "skipped" in check["detail"]  # the base has no adapted lineage
    v1 = client.get(f"/v1/models/{first['version_id']}").json()
    refs = v1["provenance"]["heldout_frames"]
    assert refs and all(r["prev"] < r["frame"] < r["next"] and np.asarray(r["poses"]).shape == (2, 4, 4) for r in refs)
    # the recorded poses are the clip's own, target -> source
    P = np.asarray(synthetic_clip.poses, dtype=np.float64)
    for r in refs:
        want = [np.linalg.inv(P[s]) @ P[r["frame"]] for s in (r["prev"], r["next"])]
        np.testing.assert_allclose(np.asarray(r["poses"]), np.stack(want), atol=1e-5)

    store = client.app.state.ctx.store
    registry, clips = ModelRegistry(store), ClipService(store, CameraService(store.db), settings)
    camera = CameraService(store.db).spec("cam")
    K = np.array(camera.intrinsics.matrix(), dtype=np.float64)
    normal_ref = np.asarray(camera.mounting.reference_normal(), dtype=np.float64)
    size = (settings.model_width, settings.model_height)
    ref = reference_triplets(registry, clips, v1["id"], "cam", 4, 8, K, camera.camera_height, normal_ref, size)
    assert ref is not None and ref.frames.shape[0] == len(refs) and tuple(ref.frames.shape[-2:]) == size[::-1]
    np.testing.assert_allclose(ref.poses.numpy(), np.asarray([r["poses"] for r in refs]), atol=1e-5)
    assert reference_triplets(registry, clips, v1["id"], "cam", 0, 8, K, camera.camera_height, normal_ref, size) is None
    assert reference_triplets(registry, clips, 1, "cam", 4, 8, K, camera.camera_height, normal_ref, size) is None  # the base
    # another camera's lineage is not this camera's road
    assert reference_triplets(registry, clips, v1["id"], "other", 4, 8, K, camera.camera_height, normal_ref, size) is None

    second = _job(settings, client, clip)
    assert second["state"] == "succeeded", second["error"]
    check = {c["name"]: c for c in second["gate"]["checks"]}["reference_photometric"]
    assert check["value"] is not None and np.isfinite(check["value"]) and "reference triplets" in check["detail"]
    assert second["gate"]["metrics"]["reference_triplets"] == len(refs)
    assert second["gate"]["metrics"]["parent_reference_photometric"] > 0


def test_a_deleted_ancestor_ends_the_lineage_and_the_job_goes_on(service):  # noqa: ANN001
    """v1 (never production) is the parent of v2; once v1 is deleted, a job from v2 finds v2's
    own triplets and stops its walk at the gap instead of failing."""
    settings, client, clip = service
    body = {"camera_id": "cam", "clip_ids": [clip], "steps": 2}
    first = _job(settings, client, clip, {**body, "promote": False})
    second = _job(settings, client, clip, {**body, "base_version": first["version_id"], "promote": True})
    assert second["state"] == "succeeded" and second["gate"]["metrics"]["reference_triplets"] > 0
    assert client.delete(f"/v1/models/{first['version_id']}").status_code == 204
    third = _job(settings, client, clip, {**body, "promote": True})
    assert third["state"] == "succeeded", third["error"]
    n_second = len(client.get(f"/v1/models/{second['version_id']}").json()["provenance"]["heldout_frames"])
    assert third["gate"]["metrics"]["reference_triplets"] == n_second  # v2's alone: v1 is gone
