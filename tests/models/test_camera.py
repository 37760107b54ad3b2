"""models/camera.py: PinholeCamera validation, resizing (pixel-centre convention), mounting normal."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from models.camera import LEVEL_NORMAL, PinholeCamera, mounting_normal, scale_intrinsics
from models.checks import GeometryInputError

K0 = [[100.0, 0.5, 63.5], [0.0, 110.0, 31.5], [0.0, 0.0, 1.0]]


@pytest.fixture
def camera() -> PinholeCamera:
    return PinholeCamera.from_matrix(K0, 128, 64, 1.5)


def test_fields_are_normalised_and_k_read_only(camera: PinholeCamera) -> None:
    assert camera.K.dtype == np.float64 and camera.size == (128, 64)
    assert isinstance(camera.width, int) and isinstance(camera.camera_height, float)
    with pytest.raises(ValueError):
        camera.K[0, 0] = 1.0
    odd = PinholeCamera(np.array(K0, np.float32), np.int64(128), np.int64(64), 2)
    assert type(odd.width) is int and odd.camera_height == 2.0 and odd.K.dtype == np.float64


@pytest.mark.parametrize(
    ("K", "width", "height", "camera_height", "message"),
    [
        (np.eye(2), 10, 10, 1.5, "finite \\(3, 3\\)"),
        ([[0.0, 0, 1], [0, 1, 1], [0, 0, 1]], 10, 10, 1.5, "fx, fy > 0"),
        ([[1.0, 0, 1], [0, -1, 1], [0, 0, 1]], 10, 10, 1.5, "fx, fy > 0"),
        ([[1.0, 0, 1], [0, 1, 1], [0, 1, 1]], 10, 10, 1.5, "last row"),
        ([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]], 10, 10, 1.5, "finite"),
        ([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]], 0, 10, 1.5, "width, height"),
        ([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]], 10, -3, 1.5, "width, height"),
        ([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]], 10, 10, -1.0, "camera_height"),
        ([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]], 10, 10, 0.0, "camera_height"),
        ([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]], 10, 10, float("nan"), "camera_height"),
        ([[1.0, 0, 1], [0, 1, 1], [0, 0, 1]], 10, 10, float("inf"), "camera_height"),
    ],
)
def test_bad_cameras_are_refused(K, width: int, height: int, camera_height: float, message: str) -> None:
    with pytest.raises(GeometryInputError, match=message):
        PinholeCamera.from_matrix(K, width, height, camera_height)


def test_resized_is_scale_intrinsics_and_keeps_the_height(camera: PinholeCamera) -> None:
    small = camera.resized(64, 48)
    assert small.size == (64, 48) and small.camera_height == camera.camera_height
    np.testing.assert_array_equal(small.K, scale_intrinsics(camera.K, (128, 64), (64, 48)))
    assert camera.resized(128, 64) is camera
    sx, sy = 0.5, 0.75
    np.testing.assert_allclose(small.K, [[100 * sx, 0.5 * sx, (63.5 + 0.5) * sx - 0.5],
                                         [0.0, 110 * sy, (31.5 + 0.5) * sy - 0.5], [0, 0, 1]])


def test_resizes_compose_and_invert(camera: PinholeCamera) -> None:
    via = camera.resized(320, 96).resized(64, 48)
    np.testing.assert_allclose(via.K, camera.resized(64, 48).K, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(camera.resized(50, 20).resized(128, 64).K, camera.K, rtol=1e-12, atol=1e-12)


def test_scale_intrinsics_maps_pixel_centres_like_cv2_resize() -> None:
    """The image centre stays the centre and the first pixel's left edge stays at -0.5."""
    K = np.array([[10.0, 0.0, (40 - 1) / 2], [0.0, 10.0, (20 - 1) / 2], [0.0, 0.0, 1.0]])
    out = scale_intrinsics(K, (40, 20), (15, 7))
    assert out[0, 2] == pytest.approx((15 - 1) / 2) and out[1, 2] == pytest.approx((7 - 1) / 2)
    edge = np.array([[10.0, 0.0, -0.5], [0.0, 10.0, -0.5], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(scale_intrinsics(edge, (40, 20), (15, 7))[:2, 2], [-0.5, -0.5])


def test_scale_intrinsics_batches_and_refuses_bad_input() -> None:
    batch = np.stack([np.array(K0), 2 * np.array(K0)])
    batch[1, 2] = (0, 0, 1)
    out = scale_intrinsics(batch, (128, 64), (64, 32))
    assert out.shape == (2, 3, 3) and out.dtype == np.float64
    np.testing.assert_array_equal(out[1], scale_intrinsics(batch[1], (128, 64), (64, 32)))
    with pytest.raises(GeometryInputError, match="K: expected shape"):
        scale_intrinsics(np.eye(4), (4, 4), (2, 2))
    with pytest.raises(GeometryInputError, match="positive"):
        scale_intrinsics(np.eye(3), (4, 0), (2, 2))


@pytest.mark.parametrize(("pitch", "roll"), [(0.0, 0.0), (10.0, 0.0), (-4.5, 0.0), (12.0, 3.0), (30.0, -7.5)])
def test_mounting_normal_is_methods_formula(pitch: float, roll: float) -> None:
    p, r = math.radians(pitch), math.radians(roll)
    expected = [-math.sin(r) * math.cos(p), -math.cos(r) * math.cos(p), -math.sin(p)]
    n = mounting_normal(pitch, roll)
    assert n.shape == (3,) and n.dtype == np.float64
    np.testing.assert_allclose(n, expected, rtol=0, atol=1e-15)
    assert abs(np.linalg.norm(n) - 1.0) < 1e-15


def test_level_camera_and_signs() -> None:
    np.testing.assert_array_equal(mounting_normal(0.0) + 0.0, LEVEL_NORMAL)
    assert mounting_normal(10.0)[2] < 0  # pitched down: the road normal leans towards -z
    assert mounting_normal(0.0, 5.0)[0] < 0  # rolled image-right down: leans towards -x


def test_k_tensor_is_a_batched_copy(camera: PinholeCamera) -> None:
    t = camera.K_tensor()
    assert t.shape == (1, 3, 3) and t.dtype == torch.float32
    assert camera.K_tensor(torch.float64).dtype == torch.float64
    t[0, 0, 0] = -1.0
    assert camera.K[0, 0] == 100.0
