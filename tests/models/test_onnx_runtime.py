"""ONNX Runtime behind ``models.predict``: the shipped variants' maps match torch's at 640x192.

What "match" means: on a random image (the input the speed benchmark used to time) gamma
within 1e-4 of torch's everywhere. On rendered road frames, where the EfficientNet model
predicts large gammas (sky and buildings, gamma ~2.5), float32 rounding alone moves gamma by
more than that: torch's own float32 forward differs from its float64 forward by up to 2.4e-4
and torch's contiguous and channels-last layouts by up to 4e-4. There a runtime matches if
it is at least as close to the float64 forward as torch's float32 forward is (within a factor
of 2), with a mean difference to torch below 1e-5 (an int8 encoder is at 3e-1).
Exporting takes tens of seconds on this CPU, so the export tests are ``slow``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from adaptation.synthetic.domains import render_clip
from models.camera import PinholeCamera
from models.checkpoint import load_checkpoint
from models.checks import GeometryInputError
from models.onnx_runtime import OnnxRuntime, cached_onnx
from models.predict import for_inference, predict, predict_batch
from models.registry import default_weights_path
from models.runtime import TorchRuntime

W, H = 640, 192
GAMMA_TOL = 1e-4  # the bar for a runtime to serve
MEAN_TOL = 1e-5


@pytest.fixture(scope="module")
def frames() -> list[tuple[np.ndarray, PinholeCamera]]:
    """Two kitti-like frames at 800x240: predict resizes them to 640x192."""
    out = []
    for f in render_clip("kitti-like", 3, seed=2, width=800, height=240)[1:]:
        out.append((f.image, PinholeCamera.from_matrix(f.K, 800, 240, float(f.camera_height))))
    return out


@pytest.fixture(scope="module", params=["gfm-effnet-lite0", "gfm-lite-mono-8m"])
def exported(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    model = for_inference(load_checkpoint(default_weights_path(request.param)).model)
    path = cached_onnx(model, request.param, W, H, tmp_path_factory.mktemp("onnx"))
    exact = _Float64(load_checkpoint(default_weights_path(request.param)).model.eval().double())
    return model, OnnxRuntime(path, model.config, threads=2), path, exact


class _Float64:
    """The torch model in float64: the reference both float32 runtimes are measured against."""

    name, fixed_size = "torch-float64", None

    def __init__(self, model: torch.nn.Module) -> None:
        self.model, self.config = model, model.config

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.inference_mode():
            out = self.model(x.double(), num_scales=1)
        return out.gamma[0].float(), out.normal.float()


@pytest.mark.slow
def test_onnx_maps_match_torch(exported, frames) -> None:  # noqa: ANN001
    torch.set_num_threads(2)
    model, runtime, _, exact_runtime = exported
    images, cameras = [f[0] for f in frames], [f[1] for f in frames]
    outs = [None, cameras[1].size]  # one at the model size, one at the image's
    ref = predict_batch(model, images, cameras, input_size=(W, H), output_sizes=outs)
    got = predict_batch(runtime, images, cameras, output_sizes=outs)
    exact = predict_batch(exact_runtime, images, cameras, input_size=(W, H), output_sizes=outs)
    # ONNX Runtime is as close to the float64 network as torch's own float32 is: worst pixel over
    # the frames (per frame the two swap places: on the shipped base's steep high-gamma pixels,
    # 2.5-3.1, each runtime is 1e-4 to 1.3e-3 off float64, the synthetic-only base's 1e-6)
    assert max(np.abs(g.gamma - e.gamma).max() for g, e in zip(got, exact)) <= \
        2 * max(np.abs(r.gamma - e.gamma).max() for r, e in zip(ref, exact))
    for r, g in zip(ref, got):
        assert g.gamma.shape == r.gamma.shape and g.model_size == (W, H)
        assert np.abs(g.gamma - r.gamma).mean() <= MEAN_TOL
        np.testing.assert_allclose(g.normal, r.normal, atol=1e-5)
        both = g.valid & r.valid
        assert both.mean() >= 0.999 * r.valid.mean()  # the validity cut moves by at most a few pixels
        np.testing.assert_allclose(g.depth[both], r.depth[both], rtol=1e-3)
        np.testing.assert_array_equal(g.height, g.gamma * g.depth)
    single = predict(runtime, images[0], cameras[0])
    np.testing.assert_allclose(single.gamma, got[0].gamma, atol=1e-6)  # batch of one vs of two


@pytest.mark.slow
def test_onnx_maps_match_torch_within_1e4_on_a_random_image(exported) -> None:  # noqa: ANN001
    torch.set_num_threads(2)
    model, runtime, _, _ = exported
    x = torch.rand(2, 3, H, W, generator=torch.Generator().manual_seed(0))
    ref, got = TorchRuntime(model).forward(x), runtime.forward(x)
    assert float((got[0] - ref[0]).abs().max()) <= GAMMA_TOL
    assert float((got[1] - ref[1]).abs().max()) <= 1e-5


@pytest.mark.slow
def test_the_graph_runs_at_its_export_size_only(exported, frames) -> None:  # noqa: ANN001
    _, runtime, path, _ = exported
    assert runtime.fixed_size == (W, H)
    with pytest.raises(GeometryInputError, match="runs at 640x192"):
        predict(runtime, frames[0][0], frames[0][1], input_size=(320, 96))
    mtime = path.stat().st_mtime_ns
    assert cached_onnx(None, path.name.rsplit("-", 1)[0], W, H, path.parent) == path  # type: ignore[arg-type]
    assert path.stat().st_mtime_ns == mtime  # cached: not exported again


def test_export_rejects_sizes_off_the_encoder_stride(tmp_path: Path) -> None:
    from models.onnx_runtime import export_onnx

    with pytest.raises(GeometryInputError, match="multiples of 32"):
        export_onnx(None, 100, 64, tmp_path / "x.onnx")  # type: ignore[arg-type]
