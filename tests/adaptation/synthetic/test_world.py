"""adaptation/synthetic/world.py: the road surface (relief signs, nominal profile) and its layout."""

from __future__ import annotations

import numpy as np

from adaptation.synthetic.world import ReliefConfig, RoadLayout, RoadWorld, WorldConfig


class TestRelief:
    def test_flat_road_has_zero_gamma(self, flat_world, render_view):
        f = render_view(flat_world(ReliefConfig(roughness=0.0)))
        assert f.road.mean() > 0.5
        assert np.abs(f.gamma[f.road]).max() < 1e-6

    def test_bumps_positive(self, flat_world, render_view):
        f = render_view(flat_world(ReliefConfig(bump_spacing=(3.0, 4.0), bump_height=(0.1, 0.12), bump_length=(0.8, 1.0))))
        h = f.height[f.road]
        assert h.max() > 0.05 and h.min() > -1e-4
        assert f.gamma[f.road].max() > 0.005

    def test_potholes_negative(self, flat_world, render_view):
        f = render_view(flat_world(ReliefConfig(pothole_prob=1.0, pothole_cell=(3.0, 2.0), pothole_depth=(0.08, 0.1),
                                             pothole_radius=(0.5, 0.6))))
        h = f.height[f.road]
        assert h.min() < -0.05 and h.max() < 1e-4
        assert f.gamma[f.road].min() < -0.005


class TestSurface:
    def test_nominal_elevation_follows_the_grade_and_its_gradient(self):
        world = RoadWorld(WorldConfig(layout=RoadLayout(camber=0.0), relief=ReliefConfig(grade=0.02)), seed=1,
                          z_min=-10, z_max=50)
        z = np.array([0.0, 10.0, 20.0])
        np.testing.assert_allclose(world.nominal(np.zeros(3), z), 0.02 * z, atol=1e-12)
        ex, ez = world.nominal_gradient(np.zeros(3), z)
        np.testing.assert_allclose(ez, 0.02)
        np.testing.assert_allclose(ex, 0.0)

    def test_camber_crowns_the_road_at_the_centre_line(self):
        lay = RoadLayout(camber=0.02)
        world = RoadWorld(WorldConfig(layout=lay), seed=1, z_min=-10, z_max=50)
        x = np.array([lay.x_left + 0.1, lay.x_centre, lay.x_right - 0.1])
        e = world.nominal(x, np.zeros(3))
        assert e[1] > e[0] and e[1] > e[2]  # water runs off to both edges
        ex, _ = world.nominal_gradient(x, np.zeros(3))
        assert ex[0] > 0 > ex[2] and abs(ex[1]) < 1e-12
        # the slope is the derivative of the elevation
        h = 1e-5
        numeric = (world.nominal(x + h, np.zeros(3)) - world.nominal(x - h, np.zeros(3))) / (2 * h)
        np.testing.assert_allclose(ex, numeric, atol=1e-6)

    def test_same_seed_same_world(self):
        cfg = WorldConfig()
        a, b = RoadWorld(cfg, seed=5, z_min=0, z_max=40), RoadWorld(cfg, seed=5, z_min=0, z_max=40)
        x, z = np.linspace(-3, 3, 7), np.linspace(1, 30, 7)
        np.testing.assert_array_equal(a.elevation(x, z, roughness=True), b.elevation(x, z, roughness=True))
        c = RoadWorld(cfg, seed=6, z_min=0, z_max=40)
        assert not np.array_equal(a.elevation(x, z, roughness=True), c.elevation(x, z, roughness=True))

    def test_layout_edges(self):
        lay = RoadLayout(lane_width=3.0, lanes_left=1, lanes_right=1, parking_lane=2.0)
        assert (lay.x_left, lay.x_centre, lay.x_right) == (-4.5, -1.5, 6.5)
        assert RoadLayout(lanes_left=0).x_centre == RoadLayout(lanes_left=0).x_left
