"""The service on ONNX Runtime: a version serves with torch until its export is ready, then
with ONNX Runtime (same maps within 1e-4 in gamma on the road range); a restart finds the
export on disk and serves with it at once."""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from models.images import png_bytes
from service_support import H, W, SyntheticClip, make_settings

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
