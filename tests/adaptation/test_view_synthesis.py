"""adaptation/view_synthesis.py: sampling convention, the depth and homography syntheses."""

from __future__ import annotations

import torch

from adaptation.view_synthesis import sample, warp_depth_path, warp_homography_path, warp_with_homography
from models import geometry as G

H, W = 32, 48  # the size of the ``scenes`` fixture's images


def test_sample_integer_pixel_convention_and_bounds() -> None:
    image = torch.rand(1, 3, H, W)
    coords = torch.zeros(1, 2, 1, 4)
    coords[0, :, 0, 0] = torch.tensor([5.0, 7.0])        # an integer pixel: exact value
    coords[0, :, 0, 1] = torch.tensor([W - 1.0, H - 1.0])  # bottom-right pixel centre: still valid
    coords[0, :, 0, 2] = torch.tensor([W - 0.5, 3.0])      # beyond the last centre: invalid
    coords[0, :, 0, 3] = torch.tensor([float("nan"), 1e12])
    out = sample(image, coords)
    torch.testing.assert_close(out.image[0, :, 0, 0], image[0, :, 7, 5])
    torch.testing.assert_close(out.image[0, :, 0, 1], image[0, :, H - 1, W - 1])
    assert out.valid[0, 0, 0].tolist() == [True, True, False, False]
    assert torch.isfinite(out.image).all()


def test_homography_warp_reproduces_target_of_a_textured_plane(scenes) -> None:
    """Source = texture seen through H^-1 (rendered exactly); warping it by H gives the target."""
    K, R, t, normal, height = scenes.plane_setup()
    Hm = G.road_homography(K, K, R, t, normal, height)
    grid = G.pixel_grid(H, W, dtype=torch.float64)[:, :2].expand(2, -1, -1, -1)
    target = scenes.plane_texture(grid)
    source = scenes.plane_texture(G.transform_pixels(torch.linalg.inv(Hm), grid))  # I_s(q) = T(H^-1 q)
    back = warp_with_homography(source, Hm)
    assert back.valid.float().mean() > 0.5
    err = (back.image - target).abs()[back.valid.expand(-1, 3, -1, -1)]
    assert err.max() < 0.02 and err.mean() < 2e-3, (float(err.max()), float(err.mean()))
    wrong = warp_with_homography(source, torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    assert (wrong.image - target).abs().mean() > 20 * err.mean()


def test_depth_and_homography_paths_sample_the_same_points(scenes) -> None:
    """METHOD.md: H (p + u_res) and proj(K (R d r + t)) coincide, so both syntheses agree."""
    K, R, t, normal, height = scenes.plane_setup()
    gen = torch.Generator().manual_seed(3)
    depth = 3.0 + 20.0 * torch.rand(2, 1, H, W, generator=gen, dtype=torch.float64)
    gamma = G.gamma_from_depth(depth, K, normal, height)
    source = scenes.smooth_texture(2, seed=4).double()
    by_depth = warp_depth_path(source, depth, K, K, R, t)
    by_flow = warp_homography_path(source, gamma, K, K, R, t, normal, height)
    assert (by_depth.valid == by_flow.valid).float().mean() > 0.99
    both = by_depth.valid & by_flow.valid
    assert both.float().mean() > 0.5
    diff = (by_depth.image - by_flow.image).abs()[both.expand(-1, 3, -1, -1)]
    assert diff.max() < 1e-9


def test_warp_depth_path_identity_pose_returns_source(scenes) -> None:
    source = scenes.smooth_texture(1)
    out = warp_depth_path(source, torch.full((1, 1, H, W), 7.0), scenes.intrinsics(), scenes.intrinsics(),
                          torch.eye(3)[None], torch.zeros(1, 3))
    assert out.valid.all()
    torch.testing.assert_close(out.image, source, atol=1e-5, rtol=0)


def test_homography_warp_by_a_pixel_shift_and_to_another_size(scenes) -> None:
    """H = translation by (+2, +1) px: the warped image is the source moved by (-2, -1)."""
    source = scenes.smooth_texture(1)
    shift = torch.tensor([[[1.0, 0.0, 2.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]])
    out = warp_with_homography(source, shift)
    torch.testing.assert_close(out.image[..., : H - 1, : W - 2], source[..., 1:, 2:], atol=1e-5, rtol=0)
    assert out.valid[..., : H - 1, : W - 2].all() and not out.valid[..., H - 1, :].any()
    small = warp_with_homography(source, torch.eye(3)[None], size=(8, 12))
    assert small.image.shape == (1, 3, 8, 12)
    torch.testing.assert_close(small.image, source[..., :8, :12], atol=1e-5, rtol=0)


def test_sample_is_differentiable_in_the_image_and_the_coordinates() -> None:
    image = torch.rand(1, 3, 6, 8, requires_grad=True)
    coords = (torch.rand(1, 2, 3, 3) * 4 + 1).requires_grad_(True)
    sample(image, coords).image.sum().backward()
    assert image.grad is not None and image.grad.abs().sum() > 0
    assert coords.grad is not None and torch.isfinite(coords.grad).all() and coords.grad.abs().sum() > 0
