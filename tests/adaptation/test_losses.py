"""Tests for adaptation/photometric.py, view_synthesis.py, road_mask.py and losses.py."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from adaptation import losses as L
from adaptation.photometric import INVALID_ERROR, automask, min_over_sources, photometric_error, ssim_error
from adaptation.road_mask import angle_probability, road_mask, spatial_prior
from adaptation.view_synthesis import sample, warp_depth_path, warp_homography_path, warp_with_homography
from models import geometry as G
from models.checks import GeometryInputError

H, W = 32, 48
DTYPES = [torch.float32, torch.float64]


def intrinsics(batch: int = 1, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    K = torch.tensor([[42.0, 0.0, 23.2], [0.0, 38.0, 14.6], [0.0, 0.0, 1.0]], dtype=dtype)
    return K.expand(batch, 3, 3).clone()


def smooth_texture(batch: int, height: int = H, width: int = W, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    """Random texture, band-limited so bilinear resampling is accurate."""
    gen = torch.Generator().manual_seed(seed)
    coarse = torch.rand(batch, 3, height // 4, width // 4, generator=gen, dtype=dtype)
    return F.interpolate(coarse, size=(height, width), mode="bicubic", align_corners=True).clamp(0, 1)


# --------------------------------------------------------------------------- photometric


@pytest.mark.parametrize("dtype", DTYPES)
def test_photometric_error_exactly_zero_for_identical_images(dtype: torch.dtype) -> None:
    a = torch.rand(2, 3, H, W, dtype=dtype)
    err = photometric_error(a, a.clone())
    assert err.shape == (2, 1, H, W)
    assert (err == 0).all()


def test_photometric_error_positive_and_bounded() -> None:
    a, b = torch.rand(2, 3, H, W), torch.rand(2, 3, H, W)
    err = photometric_error(a, b)
    assert (err > 0).float().mean() > 0.99 and (err <= 1).all()
    s = ssim_error(a, b)
    assert s.shape == (2, 3, H, W) and (s >= 0).all() and (s <= 1).all()
    torch.testing.assert_close(photometric_error(a, b, alpha=0.0), (a - b).abs().mean(1, keepdim=True))


def test_photometric_error_rejects_mismatched_shapes() -> None:
    with pytest.raises(GeometryInputError, match="shapes differ"):
        photometric_error(torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 9))
    with pytest.raises(GeometryInputError, match="floating-point"):
        photometric_error(torch.zeros(1, 3, 8, 8, dtype=torch.uint8), torch.zeros(1, 3, 8, 8, dtype=torch.uint8))


def test_min_over_sources_skips_invalid_samples() -> None:
    e0, e1 = torch.full((1, 1, 2, 2), 0.2), torch.full((1, 1, 2, 2), 0.5)
    v0 = torch.tensor([[[[True, False], [False, False]]]])
    v1 = torch.tensor([[[[True, True], [False, False]]]])
    out = min_over_sources([e0, e1], [v0, v1])
    torch.testing.assert_close(out, torch.tensor([[[[0.2, 0.5], [INVALID_ERROR, INVALID_ERROR]]]]))


def test_automask_drops_pixels_the_identity_explains() -> None:
    reproj = torch.tensor([[[[0.1, 0.3]]]])
    identity = [torch.tensor([[[[0.2, 0.2]]]]), torch.tensor([[[[0.5, 0.25]]]])]
    assert automask(reproj, identity).tolist() == [[[[True, False]]]]
    # static scene: identity error 0 everywhere, ties broken by the noise, about half kept at most
    zeros = torch.zeros(1, 1, 64, 64)
    kept = automask(zeros, [zeros], generator=torch.Generator().manual_seed(0)).float().mean()
    assert 0.3 < kept < 0.7


# --------------------------------------------------------------------------- view synthesis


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


def _plane_setup(batch: int = 2, dtype: torch.dtype = torch.float64):
    K = intrinsics(batch, dtype)
    # pitched down far enough that every pixel sees the road (horizon above the image)
    normal = G.normal_from_pitch_roll(torch.tensor([28.0, 32.0])[:batch], torch.tensor([1.0, -2.0])[:batch])
    normal = normal.to(dtype)
    height = torch.tensor([1.5, 1.2], dtype=dtype)[:batch]
    R, t = G.pose_vec_to_matrix(torch.tensor([[0.0, 0.02, 0.0], [0.01, -0.01, 0.0]], dtype=dtype)[:batch],
                                torch.tensor([[0.05, 0.0, -0.6], [-0.05, 0.02, 0.5]], dtype=dtype)[:batch])
    return K, R, t, normal, height


def plane_texture(pixels: torch.Tensor) -> torch.Tensor:
    """A smooth RGB texture evaluated at continuous pixel coordinates ``(B, 2, H, W)``."""
    u, v = pixels[:, 0:1], pixels[:, 1:2]
    channels = [0.5 + 0.2 * torch.sin(0.21 * u + 0.13 * v + c) + 0.2 * torch.cos(0.07 * u - 0.29 * v + 2 * c)
                for c in (0.0, 1.0, 2.0)]
    return torch.cat(channels, dim=1)


def test_homography_warp_reproduces_target_of_a_textured_plane() -> None:
    """Source = texture seen through H^-1 (rendered exactly); warping it by H gives the target."""
    K, R, t, normal, height = _plane_setup()
    Hm = G.road_homography(K, K, R, t, normal, height)
    grid = G.pixel_grid(H, W, dtype=torch.float64)[:, :2].expand(2, -1, -1, -1)
    target = plane_texture(grid)
    source = plane_texture(G.transform_pixels(torch.linalg.inv(Hm), grid))  # I_s(q) = T(H^-1 q)
    back = warp_with_homography(source, Hm)
    assert back.valid.float().mean() > 0.5
    err = (back.image - target).abs()[back.valid.expand(-1, 3, -1, -1)]
    assert err.max() < 0.02 and err.mean() < 2e-3, (float(err.max()), float(err.mean()))
    wrong = warp_with_homography(source, torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    assert (wrong.image - target).abs().mean() > 20 * err.mean()


def test_depth_and_homography_paths_sample_the_same_points() -> None:
    """METHOD.md: H (p + u_res) and proj(K (R d r + t)) coincide, so both syntheses agree."""
    K, R, t, normal, height = _plane_setup()
    gen = torch.Generator().manual_seed(3)
    depth = 3.0 + 20.0 * torch.rand(2, 1, H, W, generator=gen, dtype=torch.float64)
    gamma = G.gamma_from_depth(depth, K, normal, height)
    source = smooth_texture(2, seed=4).double()
    by_depth = warp_depth_path(source, depth, K, K, R, t)
    by_flow = warp_homography_path(source, gamma, K, K, R, t, normal, height)
    assert (by_depth.valid == by_flow.valid).float().mean() > 0.99
    both = by_depth.valid & by_flow.valid
    assert both.float().mean() > 0.5
    diff = (by_depth.image - by_flow.image).abs()[both.expand(-1, 3, -1, -1)]
    assert diff.max() < 1e-9


def test_warp_depth_path_identity_pose_returns_source() -> None:
    source = smooth_texture(1)
    out = warp_depth_path(source, torch.full((1, 1, H, W), 7.0), intrinsics(), intrinsics(),
                          torch.eye(3)[None], torch.zeros(1, 3))
    assert out.valid.all()
    torch.testing.assert_close(out.image, source, atol=1e-5, rtol=0)


# --------------------------------------------------------------------------- road mask


def _flat_road_depth(pitch_deg: float = 0.0):
    K = intrinsics()
    n = G.normal_from_pitch_roll(pitch_deg)
    depth = G.depth_from_gamma(torch.zeros(1, 1, H, W), K, n, torch.tensor([1.5])).depth
    return depth, K, n


def test_spatial_prior_peak_and_range() -> None:
    prior = spatial_prior(H, W)
    assert prior.shape == (1, 1, H, W)
    assert prior.min() >= 0 and prior.max() <= 1
    v, u = divmod(int(prior.flatten().argmax()), W)
    assert v == round(0.75 * H) and u == W // 2
    assert prior[0, 0, v, u] == 1.0
    assert (prior[0, 0, : H // 2 - 1] == 0).all()  # above the trapezoid
    assert prior[0, 0, H // 2 + 1, 0] == 0 and prior[0, 0, H - 1, 0] > 0  # it widens downwards


def test_road_mask_range_peak_and_detached() -> None:
    depth, K, n = _flat_road_depth()
    depth.requires_grad_(True)
    n = n.clone().requires_grad_(True)
    mask = road_mask(depth, K, n)
    assert mask.shape == (1, 1, H, W) and not mask.requires_grad
    assert mask.min() >= 0 and mask.max() <= 1
    v, u = divmod(int(mask.flatten().argmax()), W)
    assert abs(v - 0.75 * H) <= 1 and abs(u - W / 2) <= 1
    assert mask.max() > 0.99  # flat road: p_angle = 1 where the prior peaks


def test_road_mask_rejects_walls_and_tilted_normals() -> None:
    depth, K, n = _flat_road_depth()
    wall = torch.full_like(depth, 5.0)
    assert road_mask(wall, K, n).max() < 1e-6  # a fronto-parallel wall is not road
    tilted = G.normal_from_pitch_roll(20.0)  # 20 deg off the true road normal, beyond tol 15
    assert road_mask(depth, K, tilted, tol_deg=15.0).max() < 1e-6
    assert road_mask(depth, K, tilted, tol_deg=30.0).max() > 0.1


def test_angle_probability_ramp() -> None:
    tol = 10.0
    cos = torch.tensor([1.0, -1.0, math.cos(math.radians(tol)), math.cos(math.radians(5.0)), 0.0])
    p = angle_probability(cos, tol)
    assert p[0] == 1 and p[1] == 1 and p[2] == 0 and p[4] == 0 and 0 < p[3] < 1
    with pytest.raises(GeometryInputError, match="tol_deg"):
        angle_probability(cos, 0.0)


# --------------------------------------------------------------------------- normal / smoothness


@pytest.mark.parametrize("pitch", [0.0, 17.0, -4.5, 33.3])
def test_normal_loss_exactly_zero_at_reference(pitch: float) -> None:
    n = G.normal_from_pitch_roll(torch.tensor([pitch, pitch]), torch.tensor([0.0, 2.7]))
    assert (L.normal_loss(n, n.clone()) == 0).all()


def test_normal_loss_quadratic_hinge_past_threshold() -> None:
    ref = G.normal_from_pitch_roll(torch.zeros(1), dtype=torch.float64).double()
    angles = torch.linspace(0.0, 30.0, 61, dtype=torch.float64)
    preds = G.normal_from_pitch_roll(angles, dtype=torch.float64)
    loss = L.normal_loss(preds, ref.expand_as(preds), theta_thres_deg=5.0)
    cos = torch.cos(torch.deg2rad(angles))
    assert (loss.diff() > 0).all()  # grows with the angle
    below, above = angles <= 5.0, angles > 5.0
    torch.testing.assert_close(loss[below], 1 - cos[below])  # hinge inactive
    hinge = loss[above] - (1 - cos[above])
    torch.testing.assert_close(hinge, (math.cos(math.radians(5.0)) - cos[above]) ** 2)
    assert (hinge > 0).all()
    flipped = L.normal_loss(-ref, ref)
    assert flipped.item() == pytest.approx(2 + (math.cos(math.radians(5.0)) + 1) ** 2)


def test_smoothness_loss_zero_for_constant_and_scale_invariant() -> None:
    image = torch.rand(2, 3, H, W)
    assert L.smoothness_loss(torch.full((2, 1, H, W), 0.3), image) == 0
    pred = torch.rand(2, 1, H, W) + 0.1
    torch.testing.assert_close(L.smoothness_loss(3 * pred, image), L.smoothness_loss(pred, image))
    # edge-aware: the same prediction costs less where the image has edges
    flat = torch.full_like(image, 0.5)
    assert L.smoothness_loss(pred, image) < L.smoothness_loss(pred, flat)


# --------------------------------------------------------------------------- config / compute_losses


def test_loss_config_defaults_are_the_papers() -> None:
    cfg = L.LossConfig()
    assert (cfg.w_homo, cfg.w_norm, cfg.w_smooth, cfg.theta_thres_deg, cfg.ssim_alpha) == (1.0, 0.1, 0.01, 5.0, 0.85)
    assert cfg.scales == (0, 1, 2, 3) and cfg.automask and cfg.use_homography_loss
    for bad in ({"w_norm": -1.0}, {"scales": ()}, {"theta_thres_deg": 0.0}, {"ssim_alpha": 2.0}):
        with pytest.raises(ValueError):
            L.LossConfig(**bad)


def _pyramid(full: torch.Tensor) -> list[torch.Tensor]:
    return [full if s == 0 else F.avg_pool2d(full, 2**s) for s in range(4)]


def _plane_triplet():
    """A textured road plane filling the target and two sources rendered exactly through it."""
    K, R, t, normal, height = _plane_setup(dtype=torch.float32)
    grid = G.pixel_grid(H, W)[:, :2].expand(2, -1, -1, -1)
    target = plane_texture(grid)
    poses = [(R, t), (R.transpose(1, 2), -(R.transpose(1, 2) @ t.unsqueeze(-1)).squeeze(-1))]
    sources = []
    for R_s, t_s in poses:
        H_inv = torch.linalg.inv(G.road_homography(K, K, R_s, t_s, normal, height))
        sources.append(L.SourceView(image=plane_texture(G.transform_pixels(H_inv, grid)), R=R_s, t=t_s))
    return target, sources, K, normal, height


@pytest.mark.parametrize("use_homo", [True, False])
def test_compute_losses_finite_and_reduced(use_homo: bool) -> None:
    target, sources, K, normal, height = _plane_triplet()
    sigmoid = _pyramid(torch.rand(2, 1, H, W))
    gamma = [0.2 * s - 0.05 for s in sigmoid]
    cfg = L.LossConfig(use_homography_loss=use_homo)
    terms = L.compute_losses(target, sources, gamma, sigmoid, normal, K, height, normal, cfg)
    values = terms.as_dict()
    assert set(values) == {"total", "photo_depth", "photo_flow", "homography", "normal", "road_normal", "plane",
                           "pose_anchor", "smooth", "valid_fraction"}
    assert all(math.isfinite(v) for v in values.values())
    assert terms.total.ndim == 0 and values["normal"] == 0 and values["photo_flow"] == 0  # w_flow 0: not computed
    assert (values["homography"] > 0) == use_homo and values["plane"] >= 0
    expected = (values["photo_depth"] + cfg.w_homo * values["homography"] + cfg.w_plane * values["plane"]
                + cfg.w_smooth * values["smooth"])
    assert values["total"] == pytest.approx(expected, rel=1e-5)


def test_true_geometry_scores_better_than_wrong_geometry() -> None:
    """On a rendered road plane, gamma = 0 with the true normal beats a wrong gamma."""
    target, sources, K, normal, height = _plane_triplet()
    zero = [torch.zeros(2, 1, H, W)]
    sig = [torch.full((2, 1, H, W), 0.5)]
    cfg = L.LossConfig(automask=False, scales=(0,), w_flow=1.0)  # the flow path too (METHOD.md identity 3)
    right = L.compute_losses(target, sources, zero, sig, normal, K, height, normal, cfg).as_dict()
    wrong = L.compute_losses(target, sources, [z + 0.08 for z in zero], sig, normal, K, height, normal, cfg).as_dict()
    assert right["photo_depth"] < 0.5 * wrong["photo_depth"]
    assert right["photo_flow"] < 0.5 * wrong["photo_flow"]
    assert right["photo_flow"] == pytest.approx(right["photo_depth"], abs=1e-3)


def test_compute_losses_gradients_reach_gamma_and_normal() -> None:
    target, sources, K, normal, height = _plane_triplet()
    sigmoid = [s.requires_grad_(True) for s in _pyramid(torch.rand(2, 1, H, W))]
    gamma = [0.1 * s for s in sigmoid]
    n = normal.clone().requires_grad_(True)
    terms = L.compute_losses(target, sources, gamma, sigmoid, n, K, height, normal, L.LossConfig())
    terms.total.backward()
    assert all(s.grad is not None and torch.isfinite(s.grad).all() and s.grad.abs().sum() > 0 for s in sigmoid)
    assert torch.isfinite(n.grad).all() and n.grad.abs().sum() > 0


def test_compute_losses_rejects_too_few_scales() -> None:
    target, sources, K, normal, height = _plane_triplet()
    with pytest.raises(GeometryInputError, match="scales"):
        L.compute_losses(target, sources, [torch.zeros(2, 1, H, W)], [torch.zeros(2, 1, H, W)], normal, K, height,
                         normal, L.LossConfig())


def test_road_gamma_trend_finds_the_plane_behind_a_re_expressed_gamma() -> None:
    """Gauge (METHOD.md identity 5): a normal tilted by 3 deg with gamma re-expressed so that
    depth is unchanged; the plane of that depth is the true one, whatever bumps sit on it."""
    from adaptation.losses import normal_distance, road_gamma_trend
    from models.geometry import depth_from_gamma, normal_from_pitch_roll, pixel_rays

    B, H, W = 2, 48, 96
    K = torch.tensor([[60.0, 0.0, 47.0], [0.0, 62.0, 20.0], [0.0, 0.0, 1.0]]).expand(B, 3, 3).double()
    n_true = normal_from_pitch_roll(torch.tensor([1.0, 8.0]), torch.tensor([0.5, -1.0])).double()
    n_tilted = normal_from_pitch_roll(torch.tensor([4.0, 5.5]), torch.tensor([2.0, 1.0])).double()
    h_c = torch.tensor([1.65, 0.9], dtype=torch.float64)
    gamma_true = torch.zeros(B, 1, H, W, dtype=torch.float64)
    gamma_true[..., 35:40, 40:50] = 0.03  # a bump on the road
    rays = pixel_rays(K, H, W)
    gamma_tilted = gamma_true + torch.einsum("bc,bchw->bhw", n_tilted - n_true, rays)[:, None]
    d_true = depth_from_gamma(gamma_true, K, n_true, h_c).depth
    d_tilted = depth_from_gamma(gamma_tilted, K, n_tilted, h_c).depth
    road = torch.zeros(B, 1, H, W, dtype=torch.float64)
    road[..., 28:, :] = 1.0  # below the horizon
    torch.testing.assert_close(d_tilted * road, d_true * road, rtol=1e-9, atol=1e-9)
    trend = road_gamma_trend(gamma_tilted, K, road)
    found = F.normalize(n_tilted - trend, dim=1)  # the plane of the depth
    angle = torch.rad2deg(torch.acos((found * n_true).sum(1).clamp(-1, 1)))
    assert float(angle.max()) < 0.05, angle
    assert float(normal_distance(n_tilted, found).min()) > math.radians(2.0)
    # on the true plane there is no trend (zero loss), bump or not; the gradient reaches gamma
    assert float(road_gamma_trend(gamma_true, K, road).abs().max()) < 2e-4
    g = gamma_tilted.clone().requires_grad_(True)
    road_gamma_trend(g, K, road).norm(dim=1).sum().backward()
    assert g.grad is not None and float(g.grad.abs().sum()) > 0
