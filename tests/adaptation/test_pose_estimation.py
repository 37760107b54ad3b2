"""adaptation.pose_estimation against the synthetic world's exact poses (METHOD.md conventions)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from adaptation.pose_estimation import (
    EstimatedPoses,
    PairEstimate,
    PoseEstimationConfig,
    estimate_pair,
    estimate_poses,
    road_plane_from_pose,
)
from adaptation.pose_estimation.tracking import gray, track
from adaptation.synthetic import get_domain, render_clip
from models.geometry import normal_from_pitch_roll
from models.static_mask import StaticMask

DOMAIN = "high-wide-potholes"  # textured road; 640x192 keeps the metric scale well observed
W, H = 640, 192
N = 5


@pytest.fixture(scope="module")
def clip():
    frames = render_clip(DOMAIN, N, seed=1, width=W, height=H)
    cam = get_domain(DOMAIN).camera
    n_ref = normal_from_pitch_roll(cam.pitch_deg, cam.roll_deg, dtype=torch.float64)[0].numpy()
    return frames, n_ref


def _gt_rel(frames, k: int) -> np.ndarray:
    # METHOD.md: P_{k+1} = R P_k + t  <=>  T = inv(T_w_{k+1}) @ T_w_k
    return np.linalg.inv(frames[k + 1].pose) @ frames[k].pose


def _rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


def _dir_err_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


class TestEstimatePair:
    def test_accuracy_and_sign_convention(self, clip):
        frames, n_ref = clip
        for k in range(N - 1):
            est = estimate_pair(frames[k].image, frames[k + 1].image, frames[k].K, frames[k].camera_height, n_ref)
            assert isinstance(est, PairEstimate)
            assert est.ok, est.reason
            T_gt = _gt_rel(frames, k)
            assert est.T.shape == (4, 4)
            assert _rot_err_deg(est.T[:3, :3], T_gt[:3, :3]) < 0.5
            assert _dir_err_deg(est.T[:3, 3], T_gt[:3, 3]) < 4.0
            # forward driving: scene points come closer, so t_z < 0 in P_{k+1} = R P_k + t
            assert est.T[2, 3] < 0 and T_gt[2, 3] < 0
            scale_err = abs(np.linalg.norm(est.T[:3, 3]) - np.linalg.norm(T_gt[:3, 3])) / np.linalg.norm(T_gt[:3, 3])
            assert scale_err < 0.08
            assert est.scale == pytest.approx(np.linalg.norm(est.T[:3, 3]))
            assert _dir_err_deg(est.road_normal, frames[k].normal) < 2.5
            assert est.normal_angle_deg <= PoseEstimationConfig().max_normal_angle_deg
            assert est.inliers >= PoseEstimationConfig().min_inliers and est.parallax_px > 1.0
            json.dumps(est.as_dict())

    def test_refined_essential_matrix_beats_plain_ransac(self, clip):
        # USAC's local optimisation and final inlier fit against the best minimal sample alone
        frames, n_ref = clip

        def direction_errors(estimator: str) -> list[float]:
            cfg = PoseEstimationConfig(essential_estimator=estimator)
            out = []
            for k in range(N - 1):
                est = estimate_pair(frames[k].image, frames[k + 1].image, frames[k].K, frames[k].camera_height, n_ref, cfg)
                assert est.ok, est.reason
                out.append(_dir_err_deg(est.T[:3, 3], _gt_rel(frames, k)[:3, 3]))
            return out

        refined, plain = direction_errors("usac_accurate"), direction_errors("ransac")
        assert np.median(refined) < np.median(plain)
        assert max(refined) < 1.5

    def test_strided_intrinsics_give_the_same_pose(self, clip):
        # OpenCV's USAC returns no model at all for K as a 3x3 view of a 3x4 projection matrix
        # (how KITTI's calibration reads); inputs are made contiguous
        frames, n_ref = clip
        K = frames[0].K
        projection = np.zeros((3, 4))
        projection[:, :3] = K
        strided = projection[:, :3]
        assert not strided.flags["C_CONTIGUOUS"]
        a = estimate_pair(frames[0].image, frames[1].image, strided, frames[0].camera_height, n_ref)
        b = estimate_pair(frames[0].image, frames[1].image, K, frames[0].camera_height, n_ref)
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.T, b.T)

    def test_static_pair_fails(self, clip):
        frames, n_ref = clip
        img = frames[0].image
        est = estimate_pair(img, img.copy(), frames[0].K, frames[0].camera_height, n_ref)
        assert not est.ok and est.reason == "static"
        assert np.allclose(est.T, np.eye(4))
        json.dumps(est.as_dict())

    @pytest.mark.parametrize(
        "make, reason",
        [
            (lambda: (np.zeros((96, 320, 3), np.uint8),) * 2, "textureless"),
            (lambda: (np.full((16, 16, 3), 128, np.uint8),) * 2, "image_too_small"),
        ],
    )
    def test_degenerate_inputs(self, make, reason):
        a, b = make()
        K = np.array([[200.0, 0, a.shape[1] / 2], [0, 200.0, a.shape[0] / 2], [0, 0, 1]])
        est = estimate_pair(a, b, K, 1.65, np.array([0.0, -1.0, 0.0]))
        assert not est.ok and est.reason == reason

    def test_unrelated_noise_does_not_crash(self):
        rng = np.random.default_rng(0)
        a = rng.integers(0, 255, (96, 320, 3), dtype=np.uint8)
        b = rng.integers(0, 255, (96, 320, 3), dtype=np.uint8)
        K = np.array([[200.0, 0, 160], [0, 200.0, 48], [0, 0, 1]])
        est = estimate_pair(a, b, K, 1.65, np.array([0.0, -1.0, 0.0]))
        assert not est.ok and est.reason

    def test_a_static_bonnet_is_left_out_with_the_cameras_static_mask(self, clip):
        # a textured bonnet over the bottom fifth of both frames: without the mask its corners
        # hold the median track still ("static"); with it every pair is scaled within 2 %
        frames, n_ref = clip
        mask = StaticMask.from_lists([[[0, 0.8], [1, 0.8], [1, 1], [0, 1]]]).mask(H, W)
        blocks = np.random.default_rng(0).integers(0, 255, (H // 4 + 1, W // 4, 3), dtype=np.uint8)
        bonnet = np.kron(blocks, np.ones((4, 4, 1), np.uint8))[:H, :W]
        for k in range(N - 1):
            a, b = frames[k].image.copy(), frames[k + 1].image.copy()
            a[mask] = b[mask] = bonnet[mask]
            args = (a, b, frames[k].K, frames[k].camera_height, n_ref)
            assert estimate_pair(*args).reason == "static"
            est = estimate_pair(*args, static_mask=mask)
            assert est.ok, est.reason
            assert est.scale == pytest.approx(np.linalg.norm(_gt_rel(frames, k)[:3, 3]), rel=0.02)
            pa, pb = track(gray(a), gray(b), ~mask & PoseEstimationConfig().road_region.mask(H, W),
                           PoseEstimationConfig(), ~mask)
            for p in (pa, pb):  # no track starts or ends on the bonnet
                assert not mask[np.round(p[:, 1]).astype(int), np.round(p[:, 0]).astype(int)].any()
        with pytest.raises(ValueError, match="static_mask"):
            estimate_pair(frames[0].image, frames[1].image, frames[0].K, 1.0, n_ref, static_mask=mask[:-1])

    @pytest.mark.parametrize("polygon", [
        [[0, 0], [1, 0], [1, 0.05], [0, 0.05]],  # a band across the top
        [[0.38, 0], [0.62, 0], [0.62, 0.2], [0.38, 0.2]],  # a mirror mount above the lane
        [[0.4, 0.6], [0.6, 0.6], [0.6, 0.7], [0.4, 0.7]],  # a logo on the road
    ])
    def test_a_static_mask_anywhere_keeps_the_dense_road_plane(self, clip, polygon):
        # what the mask hides in frame b is NaN to the dense alignment: no window may spread it
        frames, n_ref = clip
        mask = StaticMask.from_lists([polygon]).mask(H, W)
        for k in range(N - 1):
            est = estimate_pair(frames[k].image, frames[k + 1].image, frames[k].K, frames[k].camera_height, n_ref,
                                static_mask=mask)
            assert est.ok and est.plane_model == "free", (est.reason, est.plane_model)
            assert est.scale == pytest.approx(np.linalg.norm(_gt_rel(frames, k)[:3, 3]), rel=0.02)

    def test_bad_arguments_raise(self, clip):
        frames, n_ref = clip
        with pytest.raises(ValueError):
            estimate_pair(frames[0].image, frames[1].image[:10], frames[0].K, 1.0, n_ref)
        with pytest.raises(ValueError):
            estimate_pair(frames[0].image, frames[1].image, frames[0].K, -1.0, n_ref)


class TestRoadPlaneFromPose:
    def test_gt_pose_gives_camera_height_and_normal(self, clip):
        frames, n_ref = clip
        T_gt = _gt_rel(frames, 1)
        res = road_plane_from_pose(frames[1].image, frames[2].image, frames[1].K, T_gt, n_ref, PoseEstimationConfig())
        assert res is not None
        normal, h = res
        assert _dir_err_deg(normal, frames[1].normal) < 1.5
        assert h == pytest.approx(frames[1].camera_height, rel=0.04)
        # the height is in the metric of the pose: doubling t doubles it
        T2 = T_gt.copy()
        T2[:3, 3] *= 2
        res2 = road_plane_from_pose(frames[1].image, frames[2].image, frames[1].K, T2, n_ref, PoseEstimationConfig())
        assert res2 is not None and res2[1] == pytest.approx(2 * h, rel=0.02)

    def test_the_plane_falls_back_to_the_whole_trapezoid_when_the_lane_has_no_texture(self, clip):
        frames, n_ref = clip
        cfg = PoseEstimationConfig()
        lane = cfg.plane_region.mask(H, W)
        assert lane.sum() < cfg.road_region.mask(H, W).sum()  # the lane is the trapezoid's middle
        a, b = frames[1].image.copy(), frames[2].image.copy()
        a[lane] = b[lane] = 128  # nothing to align or track in the lane
        T_gt = _gt_rel(frames, 1)
        lane_only = dataclasses.replace(cfg, road_region=cfg.plane_region)
        assert road_plane_from_pose(a, b, frames[1].K, T_gt, n_ref, lane_only) is None
        res = road_plane_from_pose(a, b, frames[1].K, T_gt, n_ref, cfg)
        assert res is not None and res[1] == pytest.approx(frames[1].camera_height, rel=0.05)

    def test_a_lead_vehicle_that_keeps_its_place_does_not_move_the_plane(self, clip):
        # a textured "vehicle" over the upper 45 % of the lane, at the same pixels in both
        # frames (it holds its distance while the road moves under the camera)
        frames, n_ref = clip
        cfg = PoseEstimationConfig()
        assert cfg.dense_static_mask
        rows = np.nonzero(cfg.plane_region.mask(H, W).any(axis=1))[0]
        top, bottom = rows[0], int(rows[0] + 0.45 * (rows[-1] - rows[0]))
        blocks = np.random.default_rng(0).integers(0, 255, ((bottom - top) // 4 + 1, 50, 3), dtype=np.uint8)
        vehicle = np.kron(blocks, np.ones((4, 4, 1), np.uint8))[: bottom - top]
        errors = {True: [], False: []}
        for k in range(N - 1):
            a, b = frames[k].image.copy(), frames[k + 1].image.copy()
            a[top:bottom, 220:420] = b[top:bottom, 220:420] = vehicle
            for masked in errors:
                res = road_plane_from_pose(a, b, frames[k].K, _gt_rel(frames, k), n_ref,
                                           dataclasses.replace(cfg, dense_static_mask=masked))
                errors[masked].append(math.inf if res is None else abs(res[1] / frames[k].camera_height - 1))
        assert max(errors[True]) < 0.04, errors
        assert max(errors[False]) > 0.2, errors  # without the auto-mask the vehicle wins a pair

    def test_zero_translation_is_none(self, clip):
        frames, n_ref = clip
        assert road_plane_from_pose(frames[0].image, frames[1].image, frames[0].K, np.eye(4), n_ref) is None


class TestEstimatePoses:
    def test_chain_reproduces_gt_step_lengths(self, clip):
        frames, n_ref = clip
        calls = []
        est = estimate_poses([f.image for f in frames], frames[0].K, frames[0].camera_height, n_ref,
                             progress=lambda d, t: calls.append((d, t)))
        assert isinstance(est, EstimatedPoses)
        assert calls[-1] == (N - 1, N - 1)
        assert est.poses.shape == (N, 4, 4) and np.allclose(est.poses[0], np.eye(4))
        assert est.pair_ok.all() and est.usable_targets() == list(range(1, N - 1))
        gt = np.stack([f.pose for f in frames])
        step_est = np.linalg.norm(np.diff(est.poses[:, :3, 3], axis=0), axis=1)
        step_gt = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
        np.testing.assert_allclose(step_est, step_gt, rtol=0.08)
        # relative poses from the chained camera-to-world poses equal the pair estimates
        for k in range(N - 1):
            np.testing.assert_allclose(np.linalg.inv(est.poses[k + 1]) @ est.poses[k], est.pairs[k].T, atol=1e-9)
        # trajectory in frame 0: heading matches GT (camera centres move along +z)
        c_gt = (np.linalg.inv(gt[0]) @ gt[-1])[:3, 3]
        assert _dir_err_deg(est.poses[-1, :3, 3], c_gt) < 3.0
        for k in range(N - 1):  # each pair's road normal, in frame k's camera
            assert _dir_err_deg(est.pairs[k].road_normal, frames[k].normal) < 2.5
        summ = est.summary()
        assert summ["pairs_ok"] == N - 1 and summ["pairs_dropped"] == 0
        json.dumps(summ)

    def test_failed_pair_is_bridged_and_flagged(self, clip):
        frames, n_ref = clip
        imgs = [frames[0].image, frames[1].image, frames[1].image, frames[2].image]  # pair 1 is static
        est = estimate_poses(imgs, frames[0].K, frames[0].camera_height, n_ref)
        assert est.pair_ok.tolist() == [True, False, True]
        assert est.pairs[1].reason == "static"
        np.testing.assert_allclose(np.linalg.inv(est.poses[2]) @ est.poses[1], est.pairs[0].T, atol=1e-9)
        assert est.usable_targets() == []
        assert est.summary()["dropped_reasons"] == {"static": 1}
        assert not np.isfinite(est.pairs[1].road_normal).any()  # a dropped pair measures no road

    def test_needs_two_frames(self, clip):
        frames, n_ref = clip
        with pytest.raises(ValueError):
            estimate_poses([frames[0].image], frames[0].K, 2.5, n_ref)


def _pair(scale: float, model: str = "free", normal=(0.0, -1.0, 0.0)):  # noqa: ANN001, ANN202
    from adaptation.pose_estimation.config import PairEstimate

    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    return PairEstimate(T=np.eye(4), ok=True, reason=None, inliers=100, inlier_ratio=0.8, parallax_px=3.0,
                        road_points=20, road_normal=np.array([0.0, -1.0, 0.0]) if model == "mounting" else n,
                        normal_angle_deg=0.0, scale=scale, plane_model=model, fitted_normal=n)


def test_a_step_out_of_line_with_its_neighbours_is_dropped() -> None:
    from adaptation.pose_estimation.estimate import _drop_inconsistent_speeds

    ones = np.ones(7)
    pairs = [_pair(s) for s in (1.0, 1.02, 0.98, 1.95, 1.01, 0.99, 1.0)]
    out = _drop_inconsistent_speeds(pairs, PoseEstimationConfig(), ones)
    assert [p.reason for p in out] == [None, None, None, "inconsistent_speed", None, None, None]
    smooth = [_pair(1.0 + 0.05 * k) for k in range(7)]  # a car speeding up is consistent
    assert all(p.ok for p in _drop_inconsistent_speeds(smooth, PoseEstimationConfig(), ones))
    # keyframe pairs spanning 2 and 4 frames of a steady creep: consistent per recorded frame
    gaps = np.array([2, 4, 2, 4, 2, 4, 2.0])
    creep = [_pair(0.1 * g) for g in gaps]
    assert all(p.ok for p in _drop_inconsistent_speeds(creep, PoseEstimationConfig(), gaps))
    assert not all(p.ok for p in _drop_inconsistent_speeds(creep, PoseEstimationConfig(), ones))


def test_mounting_fallbacks_are_undone_when_the_free_fits_agree_on_one_tilt() -> None:
    from adaptation.pose_estimation.estimate import _drop_consistent_tilts

    n_ref = np.array([0.0, -1.0, 0.0])
    tilt = (0.0, -math.cos(math.radians(7)), -math.sin(math.radians(7)))  # one real 7-degree tilt
    agreeing = [_pair(1.0, "mounting", tilt) for _ in range(4)]
    assert all(p.reason == "road_normal" for p in _drop_consistent_tilts(agreeing, n_ref, PoseEstimationConfig()))
    scattered = [_pair(1.0, "mounting", (math.sin(math.radians(a)), -1.0, 0.2 * (-1) ** k))
                 for k, a in enumerate((6, -9, 14, -20))]
    assert all(p.ok for p in _drop_consistent_tilts(scattered, n_ref, PoseEstimationConfig()))


def test_a_run_of_locked_on_steps_is_outvoted_by_the_rest_of_the_clip() -> None:
    from adaptation.pose_estimation.estimate import _drop_inconsistent_speeds

    # the first four pairs locked onto a plane too low (kitti-like, world seed 1), then steady
    scales = (1.44, 1.69, 1.51, 1.73, 1.0, 1.03, 0.98, 1.01, 1.0, 0.97, 1.02)
    out = _drop_inconsistent_speeds([_pair(s) for s in scales], PoseEstimationConfig(), np.ones(len(scales)))
    assert [p.ok for p in out] == [False] * 4 + [True] * 7
    assert {p.reason for p in out[:4]} == {"inconsistent_speed"}
    # without a majority on one line nothing is dropped
    scatter = (1.0, 1.6, 0.7, 1.3, 0.8, 1.9, 1.15)
    assert all(p.ok for p in _drop_inconsistent_speeds([_pair(s) for s in scatter], PoseEstimationConfig(), np.ones(7)))


def _moving_pair(scale: float):  # noqa: ANN202
    """A pair stepping ``scale`` metres along a fixed oblique direction."""
    direction = np.array([0.1, -0.05, -1.0]) / np.linalg.norm([0.1, -0.05, -1.0])
    T = np.eye(4)
    T[:3, 3] = scale * direction
    return dataclasses.replace(_pair(scale), T=T)


def test_speed_smoothing_removes_per_pair_scale_noise_and_keeps_a_steady_acceleration() -> None:
    from adaptation.pose_estimation.estimate import _smooth_speeds

    cfg = PoseEstimationConfig()
    true = 1.2 * np.exp(0.015 * np.arange(30))  # a car speeding up steadily: a line in log speed
    noisy = true * (1.0 + 0.05 * np.random.default_rng(0).standard_normal(30))
    out = _smooth_speeds([_moving_pair(s) for s in noisy], cfg, np.ones(30))
    smoothed = np.array([p.scale for p in out])
    assert np.sqrt(np.mean((smoothed / true - 1) ** 2)) < 0.5 * np.sqrt(np.mean((noisy / true - 1) ** 2))
    for p, s in zip(out, smoothed):  # the step is rescaled, its direction and rotation kept
        np.testing.assert_allclose(np.linalg.norm(p.T[:3, 3]), s, rtol=1e-12)
        np.testing.assert_allclose(p.T[:3, 3] / s, _moving_pair(1.0).T[:3, 3], atol=1e-12)
    exact = _smooth_speeds([_moving_pair(s) for s in true], cfg, np.ones(30))
    np.testing.assert_allclose([p.scale for p in exact], true, rtol=1e-9)
    # keyframe pairs spanning 2 and 4 frames of a steady creep: speeds per recorded frame agree
    gaps = np.array([2, 4, 2, 4, 2, 4, 2.0])
    creep = _smooth_speeds([_moving_pair(0.1 * g) for g in gaps], cfg, gaps)
    np.testing.assert_allclose([p.scale for p in creep], 0.1 * gaps, rtol=1e-9)


def test_speed_smoothing_leaves_failed_pairs_and_short_clips_alone() -> None:
    from adaptation.pose_estimation.config import failed_pair
    from adaptation.pose_estimation.estimate import _smooth_speeds

    cfg = PoseEstimationConfig()
    short = [_moving_pair(s) for s in (1.0, 1.1, 0.9, 1.05)]  # under 5 ok pairs: nothing to fit
    assert [p.scale for p in _smooth_speeds(short, cfg, np.ones(4))] == [1.0, 1.1, 0.9, 1.05]
    pairs = [_moving_pair(s) for s in (1.0, 1.1, 0.9, 1.05, 0.95, 1.0)] + [failed_pair("static")]
    out = _smooth_speeds(pairs, cfg, np.ones(7))
    assert out[-1] is pairs[-1]
    assert all(abs(p.scale - 1.0) < 0.06 for p in out[:-1])
