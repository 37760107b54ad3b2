"""adaptation/losses.py: the normal, smoothness and gauge terms and compute_losses on a
textured road plane rendered exactly (photometric, view-synthesis and road-mask terms have
their own files)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from adaptation import losses as L
from adaptation.batch import TripletBatch
from models import geometry as G
from models.checks import GeometryInputError

H, W = 32, 48  # the size of the ``scenes`` fixture's images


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


@pytest.fixture
def plane_triplet(scenes):
    """A textured road plane filling the target and two sources rendered exactly through it."""
    assert (scenes.height, scenes.width) == (H, W)
    K, R, t, normal, height = scenes.plane_setup(dtype=torch.float32)
    grid = G.pixel_grid(H, W)[:, :2].expand(2, -1, -1, -1)
    target = scenes.plane_texture(grid)
    poses = [(R, t), (R.transpose(1, 2), -(R.transpose(1, 2) @ t.unsqueeze(-1)).squeeze(-1))]
    sources = []
    for R_s, t_s in poses:
        H_inv = torch.linalg.inv(G.road_homography(K, K, R_s, t_s, normal, height))
        sources.append(L.SourceView(image=scenes.plane_texture(G.transform_pixels(H_inv, grid)), R=R_s, t=t_s))
    return target, sources, K, normal, height


@pytest.mark.parametrize("use_homo", [True, False])
def test_compute_losses_finite_and_reduced(plane_triplet, use_homo: bool) -> None:
    target, sources, K, normal, height = plane_triplet
    sigmoid = _pyramid(torch.rand(2, 1, H, W))
    gamma = [0.2 * s - 0.05 for s in sigmoid]
    cfg = L.LossConfig(use_homography_loss=use_homo)
    terms = L.compute_losses(target, sources, gamma, sigmoid, normal, K, height, normal, cfg)
    values = terms.as_dict()
    assert set(values) == {"total", "photo_depth", "homography", "normal", "plane",
                           "pose_anchor", "smooth", "valid_fraction", "keep", "keep_fraction"}
    assert all(math.isfinite(v) for v in values.values())
    assert terms.total.ndim == 0 and values["normal"] == 0
    assert (values["homography"] > 0) == use_homo and values["plane"] >= 0
    expected = (values["photo_depth"] + cfg.w_homo * values["homography"] + cfg.w_plane * values["plane"]
                + cfg.w_smooth * values["smooth"])
    assert values["total"] == pytest.approx(expected, rel=1e-5)


def test_true_geometry_scores_better_than_wrong_geometry(plane_triplet) -> None:
    """On a rendered road plane, gamma = 0 with the true normal beats a wrong gamma."""
    target, sources, K, normal, height = plane_triplet
    zero = [torch.zeros(2, 1, H, W)]
    sig = [torch.full((2, 1, H, W), 0.5)]
    cfg = L.LossConfig(automask=False, scales=(0,))
    right = L.compute_losses(target, sources, zero, sig, normal, K, height, normal, cfg).as_dict()
    wrong = L.compute_losses(target, sources, [z + 0.08 for z in zero], sig, normal, K, height, normal, cfg).as_dict()
    assert right["photo_depth"] < 0.5 * wrong["photo_depth"]


def test_pixels_outside_the_scene_count_in_no_term(plane_triplet) -> None:
    """A bonnet the network reads as an object in the bottom rows: it counts without a static
    mask, and with one over exactly those rows every term is that of the true road (the batch's
    scene keeps a pixel's margin from the mask: SSIM's window)."""
    target, sources, K, normal, height = plane_triplet
    cfg = L.LossConfig(automask=False, scales=(0,))
    sig = [torch.full((2, 1, H, W), 0.5)]
    road = torch.zeros(2, 1, H, W)
    bonnet = road.clone()
    bonnet[..., H - 8:, :] = 0.08
    static = torch.zeros(2, 1, H, W, dtype=torch.bool)
    static[..., H - 8:, :] = True
    scene = TripletBatch(frames=torch.rand(2, 3, 3, H, W), K=K, camera_height=height, normal_ref=normal,
                         static_mask=static).scene
    assert not scene[..., H - 9:, :].any() and scene[..., : H - 9, :].all()

    def terms(gamma: torch.Tensor, scene: torch.Tensor | None = None) -> dict[str, float]:
        return L.compute_losses(target, sources, [gamma], sig, normal, K, height, normal, cfg, scene).as_dict()

    unmasked, true_road = terms(bonnet), terms(road)
    assert unmasked["photo_depth"] > 1.1 * true_road["photo_depth"] and unmasked["plane"] > true_road["plane"] + 1e-3
    masked, true_masked = terms(bonnet, scene), terms(road, scene)
    for name in ("photo_depth", "homography", "plane"):
        assert masked[name] == pytest.approx(true_masked[name], rel=1e-5, abs=1e-7), name


def test_a_warp_that_samples_a_sources_static_mask_does_not_count(plane_triplet) -> None:
    """The true road's warps into the bottom band of a source: they sample its bonnet, so those
    target pixels (on the scene themselves) leave that source's valid pixels; samples well above
    the band keep theirs."""
    target, sources, K, normal, height = plane_triplet
    cfg = L.LossConfig(automask=False, scales=(0,))
    static = torch.zeros(2, 1, H, W, dtype=torch.bool)
    static[..., H - 8:, :] = True
    scene = TripletBatch(frames=torch.rand(2, 3, 3, H, W), K=K, camera_height=height, normal_ref=normal,
                         static_mask=static).scene  # rows H - 9 and below are off the scene
    road = [torch.zeros(2, 1, H, W)]
    grid = G.pixel_grid(H, W)[:, :2].expand(2, -1, -1, -1)
    into_band = 0
    for source in sources:
        plain = L.depth_path_errors(target, [source], road, normal, K, height, cfg)[0].valid
        masked = L.depth_path_errors(target, [source], road, normal, K, height, cfg, scene)[0].valid
        v = G.transform_pixels(G.road_homography(K, K, source.R, source.t, normal, height), grid)[:, 1:2]
        samples_band = scene & plain & (v > H - 9)  # every bilinear neighbour off the scene
        clear = scene & plain & (v < H - 11)
        assert masked[clear].all() and not masked[samples_band].any()
        assert not (masked & ~scene).any()
        into_band += int(samples_band.sum())
        everywhere = torch.ones_like(scene)  # a mask that covers nothing changes nothing, at the edges too
        assert torch.equal(L.depth_path_errors(target, [source], road, normal, K, height, cfg, everywhere)[0].valid,
                           plain)
    assert into_band > 0  # the test sees such pixels


@pytest.mark.parametrize("automask", [True, False])
def test_what_a_source_shows_on_its_static_mask_changes_no_term(plane_triplet, automask: bool) -> None:
    """The sources' bonnet band holding garbage instead of road: with the mask, the photometric and
    homography terms are those of the clean sources to the last bit (every sample touching it is
    out, whatever it shows); without it they differ."""
    target, sources, K, normal, height = plane_triplet
    cfg = L.LossConfig(automask=automask, scales=(0,))
    static = torch.zeros(2, 1, H, W, dtype=torch.bool)
    static[..., H - 8:, :] = True
    scene = TripletBatch(frames=torch.rand(2, 3, 3, H, W), K=K, camera_height=height, normal_ref=normal,
                         static_mask=static).scene
    garbage = [L.SourceView(image=torch.where(static, torch.rand_like(s.image), s.image), R=s.R, t=s.t)
               for s in sources]
    road, sig = [torch.zeros(2, 1, H, W)], [torch.full((2, 1, H, W), 0.5)]

    def terms(views: list[L.SourceView], scene: torch.Tensor | None) -> dict[str, float]:
        return L.compute_losses(target, views, road, sig, normal, K, height, normal, cfg, scene).as_dict()

    for name in ("photo_depth", "homography"):
        assert terms(garbage, scene)[name] == terms(sources, scene)[name], name
        assert terms(garbage, None)[name] != terms(sources, None)[name], name


def test_compute_losses_gradients_reach_gamma_and_normal(plane_triplet) -> None:
    target, sources, K, normal, height = plane_triplet
    sigmoid = [s.requires_grad_(True) for s in _pyramid(torch.rand(2, 1, H, W))]
    gamma = [0.1 * s for s in sigmoid]
    n = normal.clone().requires_grad_(True)
    terms = L.compute_losses(target, sources, gamma, sigmoid, n, K, height, normal, L.LossConfig())
    terms.total.backward()
    assert all(s.grad is not None and torch.isfinite(s.grad).all() and s.grad.abs().sum() > 0 for s in sigmoid)
    assert torch.isfinite(n.grad).all() and n.grad.abs().sum() > 0


def test_compute_losses_rejects_too_few_scales(plane_triplet) -> None:
    target, sources, K, normal, height = plane_triplet
    with pytest.raises(GeometryInputError, match="scales"):
        L.compute_losses(target, sources, [torch.zeros(2, 1, H, W)], [torch.zeros(2, 1, H, W)], normal, K, height,
                         normal, L.LossConfig())


def test_road_gamma_trend_finds_the_plane_behind_a_re_expressed_gamma() -> None:
    """Gauge (METHOD.md identity 5): a normal tilted by 3 deg with gamma re-expressed so that
    depth is unchanged; the plane of that depth is the true one, whatever bumps sit on it."""
    from adaptation.losses import road_gamma_trend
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
    assert float((n_tilted - found).norm(dim=1).min()) > math.radians(2.0)  # the chord, about the angle
    # on the true plane there is no trend (zero loss), bump or not; the gradient reaches gamma
    assert float(road_gamma_trend(gamma_true, K, road).abs().max()) < 2e-4
    g = gamma_tilted.clone().requires_grad_(True)
    road_gamma_trend(g, K, road).norm(dim=1).sum().backward()
    assert g.grad is not None and float(g.grad.abs().sum()) > 0


# --------------------------------------------------------------------------- L_keep


def test_keep_holds_to_the_parent_exactly_the_pixels_without_parallax(plane_triplet) -> None:
    """The parent puts the left half of the frame 70 m away (under a pixel of parallax in either
    source) and the right half 3 m away (parallax but for a few pixels at the focus of
    expansion): a change of the prediction where the parallax is over a pixel costs nothing in
    ``L_keep``, one of 0.1 in sigmoid space where it is under costs 0.1, and the gradient reaches
    only those pixels. The other terms do not change; ``w_keep`` 0 changes nothing."""
    target, sources, K, normal, height = plane_triplet
    depth = torch.full((2, 1, H, W), 3.0)
    depth[..., : W // 2] = 70.0
    held = L.unobservable_pixels(depth, K, sources, 1.0)
    parallax = torch.minimum(*[G.depth_parallax(depth, K, s.R, s.t) for s in sources])
    assert torch.equal(held, parallax < 1.0) and held[..., : W // 2].all()
    assert held[..., W // 2:].float().mean() < 0.05
    parent = L.ParentView(sigmoid=torch.full((2, 1, H, W), 0.4), depth=depth)
    cfg = L.LossConfig(w_keep=2.0, scales=(0,), automask=False)  # no tie-breaking noise: totals compare exactly
    gamma = [torch.zeros(2, 1, H, W)]

    def terms(sigmoid: torch.Tensor, parent: L.ParentView | None, config: L.LossConfig = cfg) -> L.LossTerms:
        return L.compute_losses(target, sources, gamma, [sigmoid], normal, K, height, normal, config, parent=parent)

    seen = terms(torch.where(held, parent.sigmoid, parent.sigmoid + 0.3), parent)
    assert seen.keep == 0.0 and seen.keep_fraction == held.float().mean().item()
    sigmoid = parent.sigmoid.clone().requires_grad_(True)
    shifted = sigmoid + torch.where(held, 0.1, 0.0)
    moved, without = terms(shifted, parent), terms(shifted, None)
    assert moved.keep == pytest.approx(0.1, rel=1e-5)
    assert moved.total.item() == pytest.approx(without.total.item() + 2.0 * 0.1, rel=1e-5)
    assert (moved.photo_depth, moved.homography, moved.plane) == (without.photo_depth, without.homography, without.plane)
    off = terms(shifted, parent, replace(cfg, w_keep=0.0))
    assert off.keep == 0.0 and off.total.item() == without.total.item()
    L._keep_loss(shifted, parent, K, sources, cfg, None)[0].backward()
    assert (sigmoid.grad[~held] == 0).all() and (sigmoid.grad[held] != 0).all()


def test_keep_holds_a_pixel_that_one_source_does_not_move(plane_triplet) -> None:
    """The minimum over sources takes a source that does not move a pixel whatever its depth, so
    one such source is enough: with the previous frame where the target is (no motion) every
    pixel is held, however much the next frame moves it; the next frame alone holds only those
    around its focus of expansion."""
    target, sources, K, normal, height = plane_triplet
    depth = torch.full((2, 1, H, W), 3.0)
    still = L.SourceView(image=target, R=torch.eye(3).expand(2, 3, 3), t=torch.zeros(2, 3))
    assert L.unobservable_pixels(depth, K, [still, sources[1]], 1.0).all()
    assert L.unobservable_pixels(depth, K, [sources[1]], 1.0).float().mean() < 0.25


def test_keep_moves_gamma_never_the_normal_and_skips_the_static_mask(plane_triplet) -> None:
    """The normal's gradient is the same with and without ``L_keep`` (the road shows the normal,
    the clip does not show the held pixels' depth); pixels off the scene are never held."""
    target, sources, K, normal, height = plane_triplet
    parent = L.ParentView(sigmoid=torch.full((2, 1, H, W), 0.4), depth=torch.full((2, 1, H, W), 70.0))
    cfg = L.LossConfig(w_keep=5.0, scales=(0,), automask=False)
    grads = []
    for config in (cfg, replace(cfg, w_keep=0.0)):
        n = normal.clone().requires_grad_(True)
        sigmoid = torch.full((2, 1, H, W), 0.45, requires_grad=True)
        L.compute_losses(target, sources, [0.2 * sigmoid - 0.05], [sigmoid], n, K, height, normal, config,
                         parent=parent).total.backward()
        grads.append((n.grad, sigmoid.grad))
    assert torch.equal(grads[0][0], grads[1][0]) and not torch.equal(grads[0][1], grads[1][1])
    scene = torch.ones(2, 1, H, W, dtype=torch.bool)
    scene[..., : H // 4, :] = False
    sig = torch.full((2, 1, H, W), 0.5)
    masked = L.compute_losses(target, sources, [0.2 * sig - 0.05], [sig], normal, K, height, normal, cfg, scene,
                              parent=parent)
    assert masked.keep_fraction == pytest.approx(0.75) and masked.keep == pytest.approx(0.1, rel=1e-5)
