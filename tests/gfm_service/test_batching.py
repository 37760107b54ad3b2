"""Micro-batching: concurrent requests share one forward and each gets its own maps."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from gfm_service.services.batching import MicroBatcher
from models.camera import PinholeCamera
from models.checks import GeometryInputError
from models.config import GfMConfig
from models.gfm import GfM
from models.predict import Prediction, predict
from models.runtime import TorchRuntime
from models.static_mask import StaticMask

CAMERA = PinholeCamera.from_matrix([[60.0, 0.0, 63.5], [0.0, 60.0, 31.5], [0.0, 0.0, 1.0]], 128, 64, 1.5)
SIZE = (64, 32)
BONNET = StaticMask.from_lists([[[0.0, 0.75], [1.0, 0.75], [1.0, 1.0], [0.0, 1.0]]])


@pytest.fixture(scope="module")
def runtime() -> TorchRuntime:
    torch.manual_seed(0)
    return TorchRuntime(GfM(GfMConfig(encoder="lite-mono-8m", width=64, height=32)).eval())


def test_concurrent_requests_share_forwards_and_keep_their_own_maps(runtime: TorchRuntime) -> None:
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 256, (64, 128, 3), dtype=np.uint8) for _ in range(6)]
    batcher = MicroBatcher(window_ms=200.0, max_batch=4)
    results: dict[int, Prediction] = {}
    barrier = threading.Barrier(len(images))

    def request(i: int) -> None:
        barrier.wait()
        results[i] = batcher.predict(runtime, images[i], CAMERA, SIZE, CAMERA.size if i % 2 else None,
                                     BONNET if i % 3 == 0 else None)

    threads = [threading.Thread(target=request, args=(i,)) for i in range(len(images))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert sorted(results) == list(range(len(images)))
    assert batcher.requests == len(images) and 2 <= batcher.batches < len(images)  # batched, capped at 4
    for i, p in results.items():
        single = predict(runtime, images[i], CAMERA, input_size=SIZE, output_size=CAMERA.size if i % 2 else None,
                         static_mask=BONNET if i % 3 == 0 else None)
        np.testing.assert_allclose(p.gamma, single.gamma, atol=1e-5)
        assert (i % 3 != 0) == bool(p.valid[-1].any())  # each request's own mask: the bonnet rows or none
        np.testing.assert_array_equal(np.isnan(p.depth), np.isnan(single.depth))


def test_an_error_reaches_the_request_that_caused_it(runtime: TorchRuntime) -> None:
    batcher = MicroBatcher(window_ms=1.0, max_batch=4)
    with pytest.raises(GeometryInputError, match="camera is stated"):
        batcher.predict(runtime, np.zeros((10, 10, 3), np.uint8), CAMERA, SIZE, None)
    assert batcher.predict(runtime, np.zeros((64, 128, 3), np.uint8), CAMERA, SIZE, None).gamma.shape == (32, 64)


def test_a_bad_request_in_a_batch_fails_alone(runtime: TorchRuntime) -> None:
    batcher = MicroBatcher(window_ms=300.0, max_batch=4)
    outcome: dict[str, object] = {}
    barrier = threading.Barrier(2)

    def request(name: str, image: np.ndarray) -> None:
        barrier.wait()
        try:
            outcome[name] = batcher.predict(runtime, image, CAMERA, SIZE, None)
        except GeometryInputError as e:
            outcome[name] = e

    threads = [threading.Thread(target=request, args=("bad", np.zeros((10, 10, 3), np.uint8))),
               threading.Thread(target=request, args=("good", np.zeros((64, 128, 3), np.uint8)))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert isinstance(outcome["bad"], GeometryInputError) and isinstance(outcome["good"], Prediction)
