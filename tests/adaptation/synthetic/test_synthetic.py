"""Synthetic road world: exact ground truth, relief signs, determinism, domains."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from adaptation.data.clips import read_clip
from adaptation.synthetic import DOMAINS, RenderSettings, get_domain, render_clip, write_domain_clip
from adaptation.synthetic.camera import CameraConfig, camera_pose
from adaptation.synthetic.render import render_frame
from adaptation.synthetic.world import ReliefConfig, RoadLayout, RoadWorld, StructureConfig, WorldConfig
from models.geometry import depth_from_gamma

W, H = 96, 32


@pytest.fixture(scope="module", params=sorted(DOMAINS))
def frame(request):
    return render_clip(request.param, 1, seed=7, width=W, height=H)[0]


def _rays(K: np.ndarray, h: int, w: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T


class TestGroundTruth:
    def test_fields(self, frame):
        assert frame.image.shape == (H, W, 3) and frame.image.dtype == np.uint8
        for m in (frame.depth, frame.gamma, frame.height):
            assert m.shape == (H, W) and m.dtype == np.float32 and np.all(np.isfinite(m))
        assert frame.valid.dtype == bool and frame.valid.mean() > 0.3
        assert frame.road.sum() > 0 and not np.any(frame.road & ~frame.valid)
        assert abs(np.linalg.norm(frame.normal) - 1) < 1e-12 and frame.normal[1] < -0.9
        assert frame.pose.shape == (4, 4) and frame.K.shape == (3, 3)
        np.testing.assert_allclose(frame.pose[:3, :3] @ frame.pose[:3, :3].T, np.eye(3), atol=1e-12)

    def test_depth_from_gamma_is_exact(self, frame):
        """depth == h_c / (gamma - n . r) on every valid pixel, with models.geometry."""
        out = depth_from_gamma(
            torch.from_numpy(frame.gamma.astype(np.float64))[None, None],
            torch.from_numpy(frame.K)[None],
            torch.from_numpy(frame.normal)[None],
            torch.tensor([frame.camera_height], dtype=torch.float64),
        )
        m = frame.valid
        assert out.valid[0, 0].numpy()[m].all()
        np.testing.assert_allclose(out.depth[0, 0].numpy()[m], frame.depth[m], rtol=2e-6)

    def test_height_is_gamma_times_depth(self, frame):
        m = frame.valid
        np.testing.assert_allclose(frame.height[m], frame.gamma[m] * frame.depth[m], atol=1e-5, rtol=1e-6)

    def test_invalid_pixels(self, frame):
        inv = ~frame.valid
        nr = _rays(frame.K, H, W) @ frame.normal
        assert np.all(frame.depth[inv] == 0) and np.all(frame.height[inv] == 0)
        np.testing.assert_allclose(frame.gamma[inv], nr[inv], atol=1e-6)

    def test_road_gamma_small(self, frame):
        """Near road pixels lie close to the plane (far ones may not: grade changes, camber)."""
        near = frame.road & (frame.depth < 15.0)
        assert np.median(np.abs(frame.height[near])) < 0.02


def _flat_world(relief: ReliefConfig) -> RoadWorld:
    cfg = WorldConfig(layout=RoadLayout(camber=0.0), relief=relief,
                      structures=StructureConfig(building_prob=0.0, wall_prob=0.0, pole_spacing=None))
    return RoadWorld(cfg, seed=3, z_min=-20, z_max=60)


def _render(world: RoadWorld, cam_height: float = 1.5, pitch: float = 10.0):
    cam = CameraConfig(fx=120.0, fy=120.0, cx=47.5, cy=15.5, ref_width=W, ref_height=H, height=cam_height, pitch_deg=pitch)
    return render_frame(world, camera_pose(world, cam, 0), cam.K, W, H, RenderSettings())


class TestRelief:
    def test_flat_road_has_zero_gamma(self):
        f = _render(_flat_world(ReliefConfig(roughness=0.0)))
        assert f.road.mean() > 0.5
        assert np.abs(f.gamma[f.road]).max() < 1e-6

    def test_bumps_positive(self):
        f = _render(_flat_world(ReliefConfig(bump_spacing=(3.0, 4.0), bump_height=(0.1, 0.12), bump_length=(0.8, 1.0))))
        h = f.height[f.road]
        assert h.max() > 0.05 and h.min() > -1e-4
        assert f.gamma[f.road].max() > 0.005

    def test_potholes_negative(self):
        f = _render(_flat_world(ReliefConfig(pothole_prob=1.0, pothole_cell=(3.0, 2.0), pothole_depth=(0.08, 0.1),
                                             pothole_radius=(0.5, 0.6))))
        h = f.height[f.road]
        assert h.min() < -0.05 and h.max() < 1e-4
        assert f.gamma[f.road].min() < -0.005

    def test_camera_height_and_pitch(self):
        f = _render(_flat_world(ReliefConfig()), cam_height=0.9, pitch=12.0)
        assert f.camera_height == pytest.approx(0.9, abs=1e-12)
        np.testing.assert_allclose(f.normal, [0.0, -np.cos(np.radians(12)), -np.sin(np.radians(12))], atol=1e-12)


class TestClip:
    def test_deterministic(self):
        a = render_clip("low-pitched-bumpy", 2, seed=11, width=64, height=24)
        b = render_clip("low-pitched-bumpy", 2, seed=11, width=64, height=24)
        for x, y in zip(a, b):
            assert np.array_equal(x.image, y.image) and np.array_equal(x.gamma, y.gamma)
        c = render_clip("low-pitched-bumpy", 1, seed=12, width=64, height=24)
        assert not np.array_equal(a[0].image, c[0].image)

    def test_motion_matches_speed(self):
        dom = get_domain("kitti-like")
        fr = render_clip(dom, 3, seed=1, width=64, height=24)
        step = np.linalg.norm(fr[2].pose[:3, 3] - fr[1].pose[:3, 3])
        assert step == pytest.approx(dom.camera.speed, rel=0.01)

    def test_intrinsics_scaled(self):
        dom = get_domain("kitti-like")
        f = render_clip(dom, 1, seed=1, width=64, height=24)[0]
        assert f.K[0, 0] == pytest.approx(dom.camera.fx * 64 / dom.camera.ref_width)

    def test_unknown_domain(self):
        with pytest.raises(KeyError, match="unknown synthetic domain"):
            get_domain("mars")

    def test_registry(self):
        assert {"kitti-like", "low-pitched-bumpy", "high-wide-potholes"} <= set(DOMAINS)
        assert len(DOMAINS) >= 5
        for name, d in DOMAINS.items():
            assert d.name == name and d.gamma_range in ("kitti", "low-pitched")

    def test_write_domain_clip(self, tmp_path):
        clip = read_clip(write_domain_clip(tmp_path / "c", "low-pitched-bumpy", 3, seed=1, width=48, height=16))
        assert clip.domain == "low-pitched-bumpy" and clip.gamma_range == (-0.5, 2.0) and clip.pitch_deg == 12.0
        np.testing.assert_allclose(clip.normal_ref, [0.0, -np.cos(np.radians(12)), -np.sin(np.radians(12))], atol=1e-12)
        assert clip.has_ground_truth and clip.poses.shape == (3, 4, 4) and clip.provenance["seed"] == 1

    def test_write_domain_clip_reports_progress_per_frame(self, tmp_path):
        calls = []
        write_domain_clip(tmp_path / "c", "kitti-like", 3, seed=1, width=48, height=16,
                          progress=lambda done, total: calls.append((done, total)))
        assert calls == [(1, 3), (2, 3), (3, 3)]
