"""adaptation/synthetic/domains.py: the domain table, deterministic clips, clips on disk."""

from __future__ import annotations

import numpy as np
import pytest

from adaptation.data.clips import read_clip
from adaptation.synthetic import DOMAINS, GAMMA_RANGES, get_domain, iter_clip, render_clip, write_domain_clip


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

    def test_get_domain_passes_configs_through_and_ranges_are_declared(self):
        dom = get_domain("kitti-like")
        assert get_domain(dom) is dom
        assert set(GAMMA_RANGES) >= {d.gamma_range for d in DOMAINS.values()}

    def test_iter_clip_yields_what_render_clip_returns(self):
        lazy = list(iter_clip("kitti-like", 2, seed=4, width=48, height=16))
        eager = render_clip("kitti-like", 2, seed=4, width=48, height=16)
        assert len(lazy) == 2
        for a, b in zip(lazy, eager):
            np.testing.assert_array_equal(a.image, b.image)
            np.testing.assert_array_equal(a.pose, b.pose)
