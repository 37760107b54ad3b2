"""The service on ONNX Runtime: a version serves with torch until its export is ready, then
with ONNX Runtime (same maps within 1e-4 in gamma on the road range); a restart finds the
export on disk and serves with it at once; the worker exports an adapted version before it
registers it (an adapter version: its base's adapter graph), so it serves on ONNX Runtime from
its first load."""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.schemas.adaptations import JobState
from gfm_service.services import jobs as job_states
from gfm_service.worker.process import run_job
from models.images import png_bytes
from models.onnx_adapters import shared_onnx_file_name
from service_support import RELAXED_GATE, H, W, SyntheticClip, make_settings, zip_bytes

pytestmark = pytest.mark.slow


def _infer(client: TestClient, clip: SyntheticClip) -> np.ndarray:
    K = clip.K
    form = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": W, "height": H,
            "camera_height": clip.camera_height, "format": "npz"}
    image = png_bytes(clip.images[2][:, :, ::-1])
    r = client.post("/v1/infer", files={"image": ("f.png", image, "image/png")},
                    data={k: repr(float(v)) if k not in ("width", "height", "format") else str(v) for k, v in form.items()})
    assert r.status_code == 200, r.text
    return np.load(io.BytesIO(r.content))["gamma"]


def _runtime_name(client: TestClient) -> str:
    ctx = client.app.state.ctx
    return ctx.cache.get(ctx.registry.production_version(None)).runtime.name


def test_versions_switch_to_their_onnx_export_and_keep_their_maps(tmp_path: Path,
                                                                  synthetic_clip: SyntheticClip) -> None:
    settings = make_settings(tmp_path, runtime="onnx")
    with TestClient(create_app(settings, start_runner=False)) as client:
        first = _infer(client, synthetic_clip)  # torch while the export runs
        deadline = time.monotonic() + 900
        while _runtime_name(client) != "onnx":
            assert time.monotonic() < deadline, "the ONNX export did not finish"
            time.sleep(1.0)
        second = _infer(client, synthetic_clip)
    road = np.abs(first) <= 0.5
    assert road.mean() > 0.3 and np.abs(second - first)[road].max() <= 1e-4
    assert list((tmp_path / "onnx").glob("*.onnx"))
    with TestClient(create_app(settings, start_runner=False)) as client:
        assert _runtime_name(client) == "onnx"  # the export on disk, no waiting
        np.testing.assert_allclose(_infer(client, synthetic_clip), second, atol=1e-6)


def test_an_adapted_version_is_exported_before_it_is_registered(tmp_path: Path,
                                                                 synthetic_clip: SyntheticClip) -> None:
    settings = make_settings(tmp_path, runtime="auto", batch_size=1, **RELAXED_GATE)  # the default runtime
    # the job runs in this process: an app on torch for the set-up, so that no background export
    # of the base traces in another thread while the job trains (the worker is its own process)
    setup = settings.model_copy(update={"runtime": "torch"})
    with TestClient(create_app(setup, start_runner=False)) as client:
        assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        clip = client.post("/v1/clips", data={"camera_id": "cam"}, files={
            "file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))}).json()["clip"]["id"]
        client.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 1, "promote": True})
        job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
        assert run_job(settings, job_id, token) is JobState.succeeded
        version = client.get(f"/v1/models/{client.get(f'/v1/adaptations/{job_id}').json()['version_id']}").json()
        base = client.get(f"/v1/models/{version['base_id']}").json()
    assert version["kind"] == "adapter"  # the default adapt mode: the base's adapter graph is what serves it
    assert (tmp_path / "onnx" / shared_onnx_file_name(base["sha256"], W, H)).is_file()
    with TestClient(create_app(settings, start_runner=False)) as client:
        ctx = client.app.state.ctx
        assert ctx.cache.get(ctx.registry.production_version("cam")).runtime.name == "onnx-adapter"  # no export waited for
