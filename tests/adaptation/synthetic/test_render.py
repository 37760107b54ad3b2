"""adaptation/synthetic/render.py: every rendered frame's ground truth is exact and consistent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from adaptation.synthetic import DOMAINS, render_clip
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
