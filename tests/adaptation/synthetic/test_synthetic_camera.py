"""adaptation/synthetic/camera.py: the rig's intrinsics and its pose along the road.

(Named test_synthetic_camera.py: tests/models/test_camera.py holds models/camera.py's tests,
and test basenames must be unique across tests/.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from adaptation.synthetic.camera import CameraConfig, camera_pose
from adaptation.synthetic.world import ReliefConfig


class TestRig:
    def test_intrinsics_matrix(self, rig):
        cam = rig()
        np.testing.assert_array_equal(cam.K, [[120.0, 0.0, 47.5], [0.0, 120.0, 15.5], [0.0, 0.0, 1.0]])

    @pytest.mark.parametrize("field", ["fx", "fy", "height", "ref_width", "ref_height"])
    def test_non_positive_fields_are_refused(self, field):
        kwargs = dict(fx=100.0, fy=100.0, cx=10.0, cy=10.0, ref_width=20, ref_height=20, height=1.5)
        kwargs[field] = 0
        with pytest.raises(ValueError, match=f"CameraConfig.{field} must be > 0"):
            CameraConfig(**kwargs)


class TestPose:
    def test_camera_height_and_pitch(self, flat_world, render_view):
        f = render_view(flat_world(), cam_height=0.9, pitch=12.0)
        assert f.camera_height == pytest.approx(0.9, abs=1e-12)
        np.testing.assert_allclose(f.normal, [0.0, -np.cos(np.radians(12)), -np.sin(np.radians(12))], atol=1e-12)

    @pytest.mark.parametrize(("pitch", "roll"), [(0.0, 0.0), (8.0, 0.0), (5.0, 3.0)])
    def test_pose_on_a_flat_road(self, flat_world, rig, pitch, roll):
        world = flat_world(ReliefConfig())
        cam = rig(cam_height=1.3, pitch=pitch, roll_deg=roll, speed=2.0)
        pose = camera_pose(world, cam, 3, z_start=1.0)
        R, C = pose.T_world_cam[:3, :3], pose.T_world_cam[:3, 3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(C, [0.0, -1.3, 1.0 + 3 * 2.0], atol=1e-12)  # y is down: up is -y
        np.testing.assert_allclose(pose.normal_world, [0.0, -1.0, 0.0], atol=1e-12)
        assert pose.camera_height == pytest.approx(1.3, abs=1e-12)
        p, r = math.radians(pitch), math.radians(roll)
        np.testing.assert_allclose(pose.normal_cam, [-math.sin(r) * math.cos(p), -math.cos(r) * math.cos(p),
                                                     -math.sin(p)], atol=1e-12)  # METHOD.md's mounting normal

    def test_suspension_rocks_the_pitch(self, flat_world, rig):
        world = flat_world()
        cam = rig(pitch=5.0, suspension_amp_deg=2.0, suspension_period=4.0)
        pitches = [math.degrees(math.asin(-camera_pose(world, cam, f).normal_cam[2])) for f in range(4)]
        np.testing.assert_allclose(pitches, [5.0, 7.0, 5.0, 3.0], atol=1e-9)
