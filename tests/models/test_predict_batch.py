"""``predict_batch`` is ``predict`` for several images in one forward; runtimes behind it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.camera import PinholeCamera
from models.checks import GeometryInputError
from models.config import GfMConfig
from models.gfm import GfM
from models.predict import predict, predict_batch
from models.runtime import GfmRuntime, TorchRuntime

CAMERAS = [PinholeCamera.from_matrix([[40.0, 0.0, 99.5], [0.0, 40.0, 99.0], [0.0, 0.0, 1.0]], 200, 100, 1.6),
           PinholeCamera.from_matrix([[90.0, 0.0, 79.5], [0.0, 90.0, 30.0], [0.0, 0.0, 1.0]], 160, 80, 2.2)]


@pytest.fixture(scope="module")
def model() -> GfM:
    torch.manual_seed(0)
    return GfM(GfMConfig(encoder="lite-mono-8m", width=64, height=32)).eval()


@pytest.fixture(scope="module")
def images() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (c.height, c.width, 3), dtype=np.uint8) for c in CAMERAS]


def test_each_batched_prediction_is_the_single_one(model: GfM, images: list[np.ndarray]) -> None:
    outs = [None, CAMERAS[1].size]
    batched = predict_batch(model, images, CAMERAS, output_sizes=outs)
    for p, image, camera, out in zip(batched, images, CAMERAS, outs):
        single = predict(model, image, camera, output_size=out)
        assert p.gamma.shape == single.gamma.shape and p.camera.size == single.camera.size
        np.testing.assert_allclose(p.gamma, single.gamma, atol=1e-5)
        np.testing.assert_allclose(p.normal, single.normal, atol=1e-6)
        np.testing.assert_array_equal(p.height, p.gamma * p.depth)
        assert p.timings.forward_ms == batched[0].timings.forward_ms  # one forward for the batch


def test_a_runtime_object_gives_the_models_maps(model: GfM, images: list[np.ndarray]) -> None:
    runtime = TorchRuntime(model)
    assert isinstance(runtime, GfmRuntime) and not isinstance(model, GfmRuntime)
    np.testing.assert_array_equal(predict(runtime, images[0], CAMERAS[0]).gamma,
                                  predict(model, images[0], CAMERAS[0]).gamma)
    assert model.training is False


def test_torch_runtime_restores_the_training_mode(images: list[np.ndarray]) -> None:
    net = GfM(GfMConfig(encoder="lite-mono-8m", width=64, height=32)).train()
    predict(TorchRuntime(net), images[0], CAMERAS[0])
    assert net.training


@pytest.mark.parametrize("n_cameras, n_sizes", [(1, None), (2, 1)])
def test_lists_of_different_lengths_are_refused(model: GfM, images: list[np.ndarray], n_cameras: int,
                                                n_sizes: int | None) -> None:
    sizes = None if n_sizes is None else [None] * n_sizes
    with pytest.raises(GeometryInputError, match="as many cameras"):
        predict_batch(model, images, CAMERAS[:n_cameras], output_sizes=sizes)
    with pytest.raises(GeometryInputError, match="N >= 1"):
        predict_batch(model, [], [])
