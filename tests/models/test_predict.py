"""The one prediction pipeline: shapes, the invalid-pixel rule, the closed form, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.camera import PinholeCamera
from models.checks import GeometryInputError
from models.config import DepthNetConfig, GfMConfig
from models.depth_net import DepthNet
from models.geometry import pixel_rays
from models.gfm import GfM
from models.predict import GammaPath, RansacOptions, predict
from models.static_mask import StaticMask

W0, H0 = 200, 100  # the image; the model runs at 64x32
# a wide lens with the horizon low in the frame: the untrained net leaves the upper rows without depth
CAMERA = PinholeCamera.from_matrix([[40.0, 0.0, 99.5], [0.0, 40.0, 99.0], [0.0, 0.0, 1.0]], W0, H0, 1.6)


@pytest.fixture(scope="module")
def model() -> GfM:
    torch.manual_seed(0)
    return GfM(GfMConfig(encoder="lite-mono-8m", width=64, height=32)).eval()


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (H0, W0, 3), dtype=np.uint8)


def test_maps_at_the_model_size_follow_the_closed_form(model: GfM, image: np.ndarray) -> None:
    p = predict(model, image, CAMERA)
    assert p.gamma.shape == p.depth.shape == p.height.shape == p.valid.shape == (32, 64)
    assert p.model_size == (64, 32) and p.camera.size == (64, 32)
    np.testing.assert_allclose(p.camera.K, CAMERA.resized(64, 32).K)
    assert p.gamma.dtype == p.depth.dtype == p.height.dtype == np.float32 and p.valid.dtype == bool
    # d = h_c / (gamma - n . r), recomputed independently in float64
    rays = pixel_rays(p.camera.K_tensor(torch.float64), 32, 64)[0].numpy()
    expected = 1.6 / (p.gamma.astype(np.float64) - np.einsum("c,chw->hw", p.normal, rays))
    assert p.valid.any()
    np.testing.assert_allclose(p.depth[p.valid], expected[p.valid], rtol=1e-4)
    assert abs(np.linalg.norm(p.normal) - 1.0) < 1e-5


def test_one_rule_for_invalid_pixels(model: GfM, image: np.ndarray) -> None:
    p = predict(model, image, CAMERA, output_size=CAMERA.size)
    # a random network sees sky in part of the frame; keep the test honest about it
    assert (~p.valid).any() and p.valid.any()
    assert np.isnan(p.depth[~p.valid]).all() and np.isnan(p.height[~p.valid]).all()
    assert np.isfinite(p.depth[p.valid]).all() and (p.depth[p.valid] > 0).all()
    assert np.isfinite(p.gamma).all()
    np.testing.assert_array_equal(p.height, p.gamma * p.depth)  # NaNs in the same places count as equal


BONNET = StaticMask.from_lists([[[0.0, 0.75], [1.0, 0.75], [1.0, 1.0], [0.0, 1.0]]])


@pytest.mark.parametrize("output_size", [None, CAMERA.size])
def test_a_static_mask_is_not_valid_and_changes_nothing_else(model: GfM, image: np.ndarray,
                                                             output_size: tuple[int, int] | None) -> None:
    plain = predict(model, image, CAMERA, output_size=output_size)
    masked = predict(model, image, CAMERA, output_size=output_size, static_mask=BONNET)
    bonnet = BONNET.mask(*plain.valid.shape)
    assert bonnet.any() and (plain.valid & bonnet).any()  # the mask takes valid pixels away
    np.testing.assert_array_equal(masked.valid, plain.valid & ~bonnet)
    assert np.isnan(masked.depth[bonnet]).all() and np.isnan(masked.height[bonnet]).all()
    np.testing.assert_array_equal(masked.depth[~bonnet], plain.depth[~bonnet])
    np.testing.assert_array_equal(masked.gamma, plain.gamma)  # gamma stays the network's, as elsewhere
    np.testing.assert_array_equal(masked.normal, plain.normal)
    np.testing.assert_array_equal(masked.height, masked.gamma * masked.depth)
    assert plain.scene is None and masked.scene is not None
    np.testing.assert_array_equal(masked.scene, ~bonnet)


def test_the_ransac_path_keeps_the_static_mask_out(image: np.ndarray) -> None:
    """A depth-only model's masked pixels carry no depth, so its RANSAC plane cannot sample them."""
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(encoder="lite-mono-8m", width=64, height=32)).eval()
    plain = predict(net, image, CAMERA, ransac=RansacOptions(iterations=200))
    masked = predict(net, image, CAMERA, ransac=RansacOptions(iterations=200), static_mask=BONNET)
    bonnet = BONNET.mask(32, 64)
    assert not masked.valid[bonnet].any() and plain.valid[bonnet].any()
    assert np.isnan(masked.depth[bonnet]).all()
    np.testing.assert_array_equal(masked.height, masked.gamma * masked.depth)
    half = StaticMask.from_lists([[[0.0, 0.5], [1.0, 0.5], [1.0, 1.0], [0.0, 1.0]]])  # the whole plane-fit region
    with pytest.raises(GeometryInputError, match="the camera's static mask leaves 50% of the image out"):
        predict(net, image, CAMERA, ransac=RansacOptions(iterations=200), static_mask=half)


def test_output_at_the_image_size_uses_the_given_intrinsics(model: GfM, image: np.ndarray) -> None:
    small = predict(model, image, CAMERA)
    full = predict(model, image, CAMERA, output_size=CAMERA.size)
    assert full.gamma.shape == (H0, W0)
    np.testing.assert_array_equal(full.camera.K, CAMERA.K)
    np.testing.assert_array_equal(full.normal, small.normal)  # one forward pass, resampled after


def test_input_size_override_and_mode_restored(model: GfM, image: np.ndarray) -> None:
    model.train()
    p = predict(model, image, CAMERA, input_size=(128, 64))
    assert model.training  # predict ran in eval mode and gave the mode back
    model.eval()
    assert p.model_size == (128, 64) and p.gamma.shape == (64, 128)
    np.testing.assert_array_equal(p.gamma, predict(model, image, CAMERA, input_size=(128, 64)).gamma)


def test_finest_scale_only_matches_the_full_decoder(model: GfM) -> None:
    x = torch.rand(1, 3, 32, 64)
    with torch.no_grad():
        all_scales, one = model(x), model(x, num_scales=1)
    assert len(one.gamma) == 1 and len(all_scales.gamma) == 4
    torch.testing.assert_close(one.gamma[0], all_scales.gamma[0], rtol=0, atol=0)


def test_depth_only_model_takes_the_ransac_path(image: np.ndarray) -> None:
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(encoder="lite-mono-8m", width=64, height=32)).eval()
    p = predict(net, image, CAMERA, ransac=RansacOptions(iterations=200))
    assert p.gamma_path is GammaPath.RANSAC and p.plane is not None
    assert p.camera_height == pytest.approx(p.plane.camera_height)
    np.testing.assert_array_equal(p.height, p.gamma * p.depth)
    with pytest.raises(GeometryInputError, match="depth-only"):
        predict(net, image, CAMERA, gamma_path=GammaPath.DIRECT)


@pytest.mark.parametrize(
    ("bad_image", "message"),
    [
        (np.zeros((H0, W0), np.uint8), "expected \\(H, W, 3\\) uint8"),
        (np.zeros((H0, W0, 3), np.float32), "expected \\(H, W, 3\\) uint8"),
        (np.zeros((H0 + 1, W0, 3), np.uint8), "stated for 200x100"),
    ],
)
def test_bad_images_are_named(model: GfM, bad_image: np.ndarray, message: str) -> None:
    with pytest.raises(GeometryInputError, match=message):
        predict(model, bad_image, CAMERA)
