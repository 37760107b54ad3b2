"""models/images.py: the one resize, the tensor conversion and PNG encoding."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from models.checks import GeometryInputError
from models.images import check_rgb, image_tensor, png_bytes, resize_rgb


@pytest.fixture
def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (12, 20, 3), dtype=np.uint8)


def test_same_size_returns_the_image_itself(image: np.ndarray) -> None:
    assert resize_rgb(image, 20, 12) is image


@pytest.mark.parametrize(("width", "height", "interpolation"), [
    (7, 5, cv2.INTER_AREA),      # both sides shrink (not by 2: there area and bilinear agree)
    (13, 24, cv2.INTER_AREA),    # one side shrinks: still area
    (40, 24, cv2.INTER_LINEAR),  # both grow
    (20, 30, cv2.INTER_LINEAR),  # one grows, the other kept
])
def test_area_when_shrinking_bilinear_otherwise(image: np.ndarray, width: int, height: int, interpolation: int) -> None:
    out = resize_rgb(image, width, height)
    assert out.shape == (height, width, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, cv2.resize(image, (width, height), interpolation=interpolation))
    other = cv2.INTER_LINEAR if interpolation == cv2.INTER_AREA else cv2.INTER_AREA
    assert not np.array_equal(out, cv2.resize(image, (width, height), interpolation=other))


def test_image_tensor_shape_range_and_channel_order() -> None:
    img = np.zeros((2, 3, 3), np.uint8)
    img[..., 0] = 255  # red
    img[1, 2, 2] = 51
    t = image_tensor(img)
    assert t.shape == (1, 3, 2, 3) and t.dtype == torch.float32
    assert float(t.min()) == 0.0 and float(t.max()) == 1.0
    assert (t[0, 0] == 1.0).all() and (t[0, 1] == 0).all()
    assert t[0, 2, 1, 2].item() == pytest.approx(0.2)
    img[0, 0, 0] = 0
    assert t[0, 0, 0, 0] == 1.0  # a copy, not a view of the array


@pytest.mark.parametrize("bad", [
    np.zeros((4, 4), np.uint8),
    np.zeros((4, 4, 4), np.uint8),
    np.zeros((4, 4, 3), np.float32),
    [[0, 0, 0]],
])
def test_image_tensor_refuses_what_is_not_rgb_uint8(bad) -> None:
    with pytest.raises(GeometryInputError, match=r"image: expected \(H, W, 3\) uint8 RGB"):
        image_tensor(bad)


def test_check_rgb_names_the_argument() -> None:
    check_rgb(np.zeros((1, 1, 3), np.uint8))
    with pytest.raises(GeometryInputError, match=r"frame 3: .* got float64 \(2, 2, 3\)"):
        check_rgb(np.zeros((2, 2, 3)), "frame 3")
    with pytest.raises(GeometryInputError, match="got list"):
        check_rgb([1, 2, 3])  # type: ignore[arg-type]


def test_png_round_trip_is_lossless(image: np.ndarray) -> None:
    data = png_bytes(image)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(decoded, image)  # BGR in, BGR out
    grey = image[..., 0].copy()
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(png_bytes(grey), np.uint8), cv2.IMREAD_UNCHANGED), grey)


@pytest.mark.parametrize("bad", [np.zeros((4, 4, 2), np.uint8), np.zeros((4, 4, 3), np.float32), [[0]]])
def test_png_bytes_refuses_what_is_not_an_image(bad: object) -> None:
    with pytest.raises(GeometryInputError, match="to encode as PNG"):
        png_bytes(bad)  # type: ignore[arg-type]
