"""adaptation/synthetic/randomize.py: domain randomisation of base training."""

from __future__ import annotations

import numpy as np

from adaptation.synthetic.domains import DOMAINS, render_clip
from adaptation.synthetic.randomize import randomized_domain


def test_randomisation_keeps_the_road_and_the_gamma_range_and_moves_the_rig_a_little():
    for name, dom in DOMAINS.items():
        rnd = randomized_domain(dom, np.random.default_rng(0))
        assert rnd.gamma_range == dom.gamma_range and rnd.world.layout == dom.world.layout
        assert rnd.world.relief == dom.world.relief and rnd.world.traffic == dom.world.traffic
        assert rnd.world.appearance != dom.world.appearance
        assert 0.9 <= rnd.camera.height / dom.camera.height <= 1.15
        assert abs(rnd.camera.pitch_deg - dom.camera.pitch_deg) <= 1.5
        assert 0.85 <= rnd.camera.fx / dom.camera.fx <= 1.2


def test_same_generator_same_domain_and_a_valid_render():
    a = randomized_domain(DOMAINS["kitti-like"], np.random.default_rng(5))
    b = randomized_domain(DOMAINS["kitti-like"], np.random.default_rng(5))
    assert a == b
    sun = np.array(a.world.appearance.sun)
    assert sun[1] < 0  # above the horizon (world Y down)
    frame = render_clip(a, 1, seed=3, width=96, height=32)[0]
    np.testing.assert_allclose(frame.gamma[frame.valid], frame.height[frame.valid] / frame.depth[frame.valid],
                               rtol=1e-4, atol=1e-6)
