"""RANSAC road-plane fit: known planes among outliers, orientation, gamma from depth."""

from __future__ import annotations

import numpy as np
import pytest

from models.road_region import GATE_ROAD_REGION, PAPER_ROAD_REGION, PRIOR_ROAD_REGION, RoadRegion
from models.ransac import (
    fit_road_plane,
    gamma_from_depth_ransac,
    pixel_points,
)
from models.checks import GeometryInputError


def _pitched_normal(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Up normal of a road seen by a camera pitched down by ``pitch`` and rolled by ``roll``."""
    p, r = np.deg2rad(pitch_deg), np.deg2rad(roll_deg)
    n = np.array([np.sin(r), -np.cos(p) * np.cos(r), -np.sin(p) * np.cos(r)])
    return n / np.linalg.norm(n)


def _plane_points(normal: np.ndarray, h_c: float, n_in: int, n_out: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n_in`` points on ``n . P + h_c = 0`` (plus Gaussian noise along n) and ``n_out`` outliers."""
    rng = np.random.default_rng(seed)
    # Two in-plane directions and the foot point -h_c n.
    a = np.cross(normal, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    st = rng.uniform(-15, 15, size=(n_in, 2))
    on = -h_c * normal + st[:, :1] * a + st[:, 1:] * b
    on += rng.normal(0, noise, size=(n_in, 1)) * normal
    out = rng.uniform([-15, -4, 1], [15, 2, 40], size=(n_out, 3))
    out = out[np.abs(out @ normal + h_c) > 0.05]  # real outliers: clearly off the plane
    pts = np.concatenate([on, out])
    truth = np.concatenate([np.ones(len(on), bool), np.zeros(len(out), bool)])
    perm = rng.permutation(len(pts))
    return pts[perm], truth[perm]


@pytest.mark.parametrize(("pitch", "roll", "h_c"), [(0.0, 0.0, 1.65), (12.0, 2.0, 0.9), (-3.0, -4.0, 2.4)])
def test_recovers_known_plane_among_40pct_outliers(pitch: float, roll: float, h_c: float) -> None:
    normal = _pitched_normal(pitch, roll)
    pts, truth = _plane_points(normal, h_c, n_in=3000, n_out=2100, noise=0.002, seed=3)
    assert 0.38 < (~truth).mean() < 0.42
    fit = fit_road_plane(pts, seed=0)
    angle = np.degrees(np.arccos(np.clip(fit.normal @ normal, -1, 1)))
    assert angle < 0.05
    assert fit.camera_height == pytest.approx(h_c, abs=2e-3)
    assert fit.normal @ np.array([0.0, -1.0, 0.0]) > 0  # points up in the OpenCV frame
    assert np.linalg.norm(fit.normal) == pytest.approx(1.0)
    assert fit.inliers.shape == (len(pts),)
    assert fit.inliers[truth].mean() > 0.99  # recall of true road points
    assert fit.inliers[~truth].mean() < 0.01
    assert fit.inlier_ratio == pytest.approx(fit.inliers.mean())


def test_normal_orientation_does_not_depend_on_point_order() -> None:
    pts, _ = _plane_points(_pitched_normal(5.0, 0.0), 1.5, 500, 0, 0.0, seed=1)
    a = fit_road_plane(pts, iterations=200, seed=0)
    b = fit_road_plane(pts[::-1].copy(), iterations=200, seed=7)
    assert np.allclose(a.normal, b.normal, atol=1e-9)
    assert a.camera_height == pytest.approx(1.5) and b.camera_height == pytest.approx(1.5)


def test_seed_makes_fit_deterministic() -> None:
    pts, _ = _plane_points(_pitched_normal(2.0, 1.0), 1.2, 400, 300, 0.003, seed=5)
    a, b = fit_road_plane(pts, iterations=500, seed=11), fit_road_plane(pts, iterations=500, seed=11)
    assert np.array_equal(a.normal, b.normal) and np.array_equal(a.inliers, b.inliers)


def test_bad_input_raises() -> None:
    with pytest.raises(GeometryInputError, match="points"):
        fit_road_plane(np.zeros((10, 2)))
    with pytest.raises(GeometryInputError, match="at least 3"):
        fit_road_plane(np.zeros((2, 3)))
    with pytest.raises(GeometryInputError, match="inf or NaN"):
        fit_road_plane(np.array([[0, 0, 1.0], [1, 0, 1], [0, 1, np.nan]]))
    with pytest.raises(GeometryInputError, match="degenerate"):
        fit_road_plane(np.array([[0.0, 1, 1], [0, 1, 2], [0, 1, 3], [0, 1, 4]]), iterations=50)


def test_the_papers_road_region() -> None:
    roi = PAPER_ROAD_REGION.mask(64, 128)
    assert roi.shape == (64, 128) and roi.dtype == bool
    assert not roi[: int(0.55 * 64)].any()
    assert roi[-1].all()  # full-width bottom row
    top_row = roi[int(np.ceil(0.55 * 64))]
    assert 0.35 * 128 < top_row.sum() < 0.5 * 128
    assert np.array_equal(roi, roi[:, ::-1])  # symmetric about u = W / 2


def test_pixel_points_asymmetric_intrinsics() -> None:
    K = np.array([[200.0, 0, 10.0], [0, 100.0, 5.0], [0, 0, 1]])
    depth = np.full((8, 16), 2.0)
    P = pixel_points(depth, K)
    # pixel (u=14, v=3): X = 2 (14 - 10) / 200, Y = 2 (3 - 5) / 100, Z = 2
    assert np.allclose(P[3, 14], [0.04, -0.04, 2.0])


def _road_scene(h: int, w: int, h_c: float, pitch_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth of a pitched plane with a 20 cm box on it, and the true gamma."""
    K = np.array([[0.9 * w, 0, w / 2 - 0.3], [0, 1.1 * w, h / 2 + 0.7], [0, 0, 1]])
    normal = _pitched_normal(pitch_deg, 0.0)
    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    denom = -(rays @ normal)  # gamma = 0 road: d = h_c / (0 - n . r)
    with np.errstate(divide="ignore"):
        depth = np.where(denom > 1e-3, h_c / denom, 0.0)
    gamma = np.where(depth > 0, 0.0, np.nan)
    bump = (v > 0.8 * h) & (np.abs(u - w / 2) < 0.1 * w)
    g_bump = 0.03
    depth = np.where(bump, h_c / (g_bump + denom), depth)  # points with gamma = 0.03
    gamma = np.where(bump, g_bump, gamma)
    return depth, K, gamma


def test_gamma_from_depth_recovers_plane_and_bump() -> None:
    depth, K, gamma_true = _road_scene(64, 128, h_c=1.3, pitch_deg=8.0)
    res = gamma_from_depth_ransac(depth, K, iterations=2000)
    assert res.plane.camera_height == pytest.approx(1.3, abs=1e-6)
    assert res.plane.normal @ _pitched_normal(8.0, 0.0) == pytest.approx(1.0, abs=1e-9)
    assert np.array_equal(res.valid, depth > 0)
    assert np.isnan(res.gamma[~res.valid]).all()
    assert np.allclose(res.gamma[res.valid], gamma_true[res.valid], atol=1e-9)
    assert (res.gamma[res.valid] >= -1e-9).all()  # things on the road have gamma >= 0


def test_gamma_from_depth_respects_range_and_mask() -> None:
    depth, K, _ = _road_scene(32, 64, h_c=1.65, pitch_deg=0.0)
    # Only near points enter the fit, but every pixel with depth gets gamma.
    depth = depth.copy()
    far = depth > 20.0
    depth[far] *= 0.8  # far points lifted off the plane (gamma > 0): they must not tilt the fit
    res = gamma_from_depth_ransac(depth, K, max_depth=20.0, iterations=200)
    assert res.plane.camera_height == pytest.approx(1.65, abs=1e-9)
    assert res.valid[far].all() and (res.gamma[far] > 0).all()
    with pytest.raises(GeometryInputError, match="usable points"):
        gamma_from_depth_ransac(depth, K, valid=np.zeros_like(depth, bool))
    with pytest.raises(GeometryInputError, match="roi"):
        gamma_from_depth_ransac(depth, K, roi=np.ones((3, 3), bool))


def test_a_road_region_is_checked_and_scales_with_the_image() -> None:
    with pytest.raises(GeometryInputError, match="RoadRegion"):
        RoadRegion(top=1.0, top_width=0.4, bottom_width=1.0)
    with pytest.raises(GeometryInputError, match="height/width"):
        PAPER_ROAD_REGION.mask(0, 10)
    small, large = PAPER_ROAD_REGION.mask(32, 64), PAPER_ROAD_REGION.mask(128, 256)
    assert abs(small.mean() - large.mean()) < 0.02  # fractions of the image: the same share at every size
    # the gate's region is inside the paper's, which is inside the prior's support
    for h, w in ((96, 320), (192, 640)):
        gate, paper, prior = (r.mask(h, w) for r in (GATE_ROAD_REGION, PAPER_ROAD_REGION, PRIOR_ROAD_REGION))
        assert not (gate & ~paper).any() and not (paper & ~prior).any()
