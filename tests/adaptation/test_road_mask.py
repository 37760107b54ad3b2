"""adaptation/road_mask.py: the spatial prior, the angle ramp and the detached road mask."""

from __future__ import annotations

import math

import pytest
import torch

from adaptation.road_mask import angle_probability, road_mask, spatial_prior
from models.road_region import RoadRegion
from models import geometry as G
from models.checks import GeometryInputError

H, W = 32, 48


@pytest.fixture
def flat_road(scenes):
    """Depth of a level road 1.5 m below a level camera, its intrinsics and normal."""
    K = scenes.intrinsics()
    n = G.normal_from_pitch_roll(0.0)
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


def test_road_mask_range_peak_and_detached(flat_road) -> None:
    depth, K, n = flat_road
    depth.requires_grad_(True)
    n = n.clone().requires_grad_(True)
    mask = road_mask(depth, K, n)
    assert mask.shape == (1, 1, H, W) and not mask.requires_grad
    assert mask.min() >= 0 and mask.max() <= 1
    v, u = divmod(int(mask.flatten().argmax()), W)
    assert abs(v - 0.75 * H) <= 1 and abs(u - W / 2) <= 1
    assert mask.max() > 0.99  # flat road: p_angle = 1 where the prior peaks


def test_road_mask_rejects_walls_and_tilted_normals(flat_road) -> None:
    depth, K, n = flat_road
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


def test_spatial_prior_options_move_and_narrow_it() -> None:
    wide, narrow = spatial_prior(H, W), spatial_prior(H, W, sigma_u_frac=0.05)
    assert narrow.sum() < 0.5 * wide.sum() and narrow.max() == 1.0
    low_roi = spatial_prior(H, W, region=RoadRegion(top=0.8, top_width=0.4, bottom_width=1.0))
    assert (low_roi[0, 0, : int(0.8 * H) - 1] == 0).all() and low_roi.sum() < wide.sum()
    assert spatial_prior(H, W, dtype=torch.float64).dtype == torch.float64
    with pytest.raises(GeometryInputError, match="sigmas"):
        spatial_prior(H, W, sigma_v_frac=0.0)


def test_road_mask_checks_its_inputs(flat_road) -> None:
    depth, K, n = flat_road
    with pytest.raises(GeometryInputError, match="depth"):
        road_mask(depth[:, 0], K, n)
    with pytest.raises(GeometryInputError, match="normal_pred"):
        road_mask(depth, K, 2 * n)
    for spacing in (1, 2):
        mask = road_mask(depth, K, n, spacing=spacing)
        # the outermost rows and columns: the reflected stencil is degenerate, no normal
        assert (mask[..., -1, :] == 0).all() and (mask[..., :, 0] == 0).all() and (mask[..., :, -1] == 0).all()
        torch.testing.assert_close(mask[..., -2, W // 2], spatial_prior(H, W)[..., -2, W // 2])  # p_angle = 1
