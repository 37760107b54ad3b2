"""``gfm predict`` and ``POST /v1/infer`` are one pipeline: identical arrays for one frame.

Both run the shipped base weights at their own input size (320x96) on a 400x120 frame, so
the resize, the intrinsics scaling, the forward pass, the closed forms and the invalid-pixel
rule are all exercised; the arrays must be equal bit for bit, NaNs in the same places. So on
ONNX Runtime: ``gfm predict --runtime onnx`` exports the graph, and a service pointed at the
same export directory serves with that file.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from adaptation.synthetic.domains import render_clip
from gfm_service.app import create_app
from gfm_service.cli import main
from gfm_service.schemas.inference import META_HEADER
from service_support import make_settings

THREADS = 2


@pytest.fixture(scope="module")
def frame(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray, float]:
    f = render_clip("high-wide-potholes", 3, seed=1, width=400, height=120)[1]  # a fifth of it sky
    path = tmp_path_factory.mktemp("frame") / "frame.png"
    assert cv2.imwrite(str(path), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
    return path, f.K, float(f.camera_height)


@pytest.fixture(scope="module", params=["torch", pytest.param("onnx", marks=pytest.mark.slow)])
def runtime(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="module")
def onnx_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("onnx")


@pytest.fixture(scope="module")
def cli_out(frame: tuple[Path, np.ndarray, float], runtime: str, onnx_dir: Path,
            tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``gfm predict``'s output directory; on ONNX Runtime its export lands in ``onnx_dir``
    before the service starts, so the service can only serve with that file."""
    path, K, h_c = frame
    out = tmp_path_factory.mktemp("cli") / "pred"
    assert main(["predict", str(path), "--fx", repr(float(K[0, 0])), "--fy", repr(float(K[1, 1])),
                 "--cx", repr(float(K[0, 2])), "--cy", repr(float(K[1, 2])), "--camera-height", repr(h_c),
                 "--out", str(out), "--threads", str(THREADS), "-q", "--runtime", runtime,
                 "--onnx-dir", str(onnx_dir)]) == 0
    return out


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory, runtime: str, onnx_dir: Path,
           cli_out: Path) -> Iterator[TestClient]:
    # no size override: the service runs the checkpoint at its own input size, as the CLI does;
    # both on the same runtime (ONNX Runtime matches torch to 1e-4, not bit for bit) and on
    # 2 threads (a float sum split over another thread count differs in its last bits)
    settings = make_settings(tmp_path_factory.mktemp("gfm-data"), model_width=None, model_height=None,
                             api_torch_threads=THREADS, runtime=runtime, onnx_dir=onnx_dir)
    with TestClient(create_app(settings, start_runner=False)) as c:
        yield c


def _serving_runtime(client: TestClient) -> str:
    ctx = client.app.state.ctx
    return ctx.cache.get(ctx.registry.production_version(None)).runtime.name


def test_cli_and_service_return_identical_arrays(frame: tuple[Path, np.ndarray, float], client: TestClient,
                                                 runtime: str, cli_out: Path) -> None:
    path, K, h_c = frame
    fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    out = cli_out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["model"]["runtime"] == runtime
    assert _serving_runtime(client) == runtime  # on ONNX Runtime: the CLI's export, found at start-up

    form = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": 400, "height": 120, "camera_height": h_c, "format": "npz"}
    r = client.post("/v1/infer", files={"image": ("frame.png", path.read_bytes(), "image/png")},
                    data={k: repr(v) if isinstance(v, float) else str(v) for k, v in form.items()})
    assert r.status_code == 200, r.text
    served = np.load(io.BytesIO(r.content))
    meta = json.loads(r.headers[META_HEADER])

    assert meta["width"] == 320 and meta["height"] == 96 and summary["model_size"] == [320, 96]
    valid = np.load(out / "valid.npy")
    assert valid.any() and (~valid).any()  # the frame has sky: the invalid-pixel rule is exercised
    for name in ("gamma", "depth", "height", "valid"):
        np.testing.assert_array_equal(served[name], np.load(out / f"{name}.npy"), err_msg=name)
    np.testing.assert_array_equal(meta["normal"], summary["normal"])
    np.testing.assert_allclose([[meta["intrinsics"]["fx"], 0, meta["intrinsics"]["cx"]],
                                [0, meta["intrinsics"]["fy"], meta["intrinsics"]["cy"]], [0, 0, 1]],
                               summary["intrinsics"], rtol=0, atol=1e-12)
    # the one rule: height == gamma * depth where valid, NaN (in depth and height) elsewhere
    np.testing.assert_array_equal(served["height"], served["gamma"] * served["depth"])
    assert np.isnan(served["depth"][~valid]).all()
