"""A camera's running mean in the service: a job keeps ``max(1 / (n + 1), W)`` of its step, n
counted over the camera's adaptations in the parent's lineage (gfm_service/worker/lineage.py),
through the real worker; the version records the weight it was made with."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from fastapi.testclient import TestClient

from adaptation.adapt import LINEAGE_MIN_STEP_WEIGHT
from gfm_service.app import create_app
from gfm_service.services import jobs as job_states
from gfm_service.services.registry import ModelRegistry
from gfm_service.worker.lineage import adapted_ancestors
from gfm_service.worker.process import run_job
from service_support import RELAXED_GATE, make_settings, zip_bytes


@contextmanager
def _service(tmp_path, synthetic_clip, **overrides) -> Iterator[tuple]:  # noqa: ANN001, ANN003
    settings = make_settings(tmp_path, batch_size=1, **RELAXED_GATE, **overrides)
    with TestClient(create_app(settings, start_runner=False)) as client:
        assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        clip = client.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                           data={"camera_id": "cam"}).json()["clip"]["id"]
        yield settings, client, clip


def _job(settings, client, clip: int, **body) -> dict:  # noqa: ANN001, ANN003
    job = client.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 2, **body})
    job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
    assert job_id == job.json()["id"]
    run_job(settings, job_id, token)
    out = client.get(f"/v1/adaptations/{job_id}").json()
    assert out["version_id"] is not None, out["error"]
    return client.get(f"/v1/models/{out['version_id']}").json()


def test_each_job_keeps_one_over_n_plus_one_of_its_step_down_to_the_floor(tmp_path, synthetic_clip) -> None:  # noqa: ANN001
    with _service(tmp_path, synthetic_clip, adapt_min_step_weight=0.4) as (settings, client, clip):
        first = _job(settings, client, clip, promote=False)
        assert first["provenance"]["step_weight"] == 1.0  # from the base: the whole step
        second = _job(settings, client, clip, base_version=first["id"], promote=False)
        assert second["provenance"]["step_weight"] == 0.5
        third = _job(settings, client, clip, base_version=second["id"], promote=False)
        assert third["provenance"]["step_weight"] == 0.4  # 1/3 is below the floor
        registry = ModelRegistry(client.app.state.ctx.store)
        assert adapted_ancestors(registry, third["id"], "cam", 10) == 3
        assert adapted_ancestors(registry, third["id"], "cam", 2) == 2  # counted up to the limit
        assert adapted_ancestors(registry, third["id"], "other", 10) == 0  # another camera's lineage
        assert adapted_ancestors(registry, first["parent_id"], "cam", 10) == 0  # the base
        # a deleted ancestor ends the walk: second's lineage is then second alone
        assert client.delete(f"/v1/models/{first['id']}").status_code == 204
        assert adapted_ancestors(registry, second["id"], "cam", 10) == 1
        again = _job(settings, client, clip, base_version=second["id"], promote=False)
        assert again["provenance"]["step_weight"] == 0.5


def test_the_default_is_the_librarys_whole_step_and_a_floor_halves_the_next(tmp_path, synthetic_clip) -> None:  # noqa: ANN001
    with _service(tmp_path / "default", synthetic_clip) as (settings, client, clip):
        assert settings.adapt_min_step_weight == LINEAGE_MIN_STEP_WEIGHT == 1.0
        first = _job(settings, client, clip, promote=True)
        second = _job(settings, client, clip, promote=True)  # from production: the first
        assert first["provenance"]["step_weight"] == second["provenance"]["step_weight"] == 1.0
    with _service(tmp_path / "half", synthetic_clip, adapt_min_step_weight=0.5) as (settings, client, clip):
        first = _job(settings, client, clip, promote=True)
        second = _job(settings, client, clip, promote=True)
        assert (first["provenance"]["step_weight"], second["provenance"]["step_weight"]) == (1.0, 0.5)


def test_the_keep_weight_reaches_the_jobs_objective_and_its_record(tmp_path, synthetic_clip) -> None:  # noqa: ANN001
    """GFM_ADAPT_KEEP_WEIGHT (the other per-job setting of the objective) is what the job trains
    with: off by default, the version records 0 and no L_keep; at 1 the last step held some
    pixels, and the version records the weight."""
    with _service(tmp_path / "off", synthetic_clip) as (settings, client, clip):
        off = _job(settings, client, clip, promote=False)
        assert off["provenance"]["keep_weight"] == 0.0 and off["provenance"]["final_terms"]["keep_fraction"] == 0.0
    with _service(tmp_path / "on", synthetic_clip, adapt_keep_weight=1.0) as (settings, client, clip):
        on = _job(settings, client, clip, promote=False)
        assert on["provenance"]["keep_weight"] == 1.0 and 0 < on["provenance"]["final_terms"]["keep_fraction"] < 1
