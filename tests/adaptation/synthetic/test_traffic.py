"""adaptation/synthetic/world.py traffic: vehicles of real proportions on wheels, their
ground truth, their shadows, and worlds without traffic left exactly as they were."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from adaptation.synthetic.camera import CameraConfig, camera_pose
from adaptation.synthetic.domains import DOMAINS, HELD_OUT_DOMAINS, TRAINING_DOMAINS, get_domain, render_clip
from adaptation.synthetic.render import RenderSettings, render_frame
from adaptation.synthetic.world import (
    BUS,
    CAR,
    TRUCK,
    VEHICLE_TYPES,
    WHEEL,
    ReliefConfig,
    RoadLayout,
    RoadWorld,
    StructureConfig,
    TrafficConfig,
    WorldConfig,
)

EMPTY = StructureConfig(building_prob=0.0, wall_prob=0.0, pole_spacing=None)


def _queue_world(mix: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0), **traffic: float) -> RoadWorld:
    cfg = WorldConfig(layout=RoadLayout(camber=0.0, lanes_left=0), relief=ReliefConfig(roughness=0.0), structures=EMPTY,
                      traffic=TrafficConfig(mix=mix, ego_queue_gap=(2.0, 2.0), ego_queue_start=(8.0, 8.0),
                                            lane_gap=None, **traffic))
    return RoadWorld(cfg, seed=4, z_min=-20, z_max=60, drive_end=0.0)


def _camera() -> CameraConfig:
    return CameraConfig(fx=200.0, fy=200.0, cx=79.5, cy=39.5, ref_width=160, ref_height=80, height=1.5)


class TestVehicles:
    def test_the_queue_starts_beyond_the_drive_and_stands_on_wheels_above_the_road(self):
        world = _queue_world()
        body = world.boxes.kind == CAR
        wheels = world.boxes.kind == WHEEL
        assert body.sum() >= 3 and wheels.sum() == 4 * body.sum()
        first = np.argmin(np.where(body, world.boxes.lo[:, 2], np.inf))
        assert world.boxes.lo[first, 2] == pytest.approx(8.0)  # drive_end 0 + ego_queue_start
        car = VEHICLE_TYPES[0]
        underside = -world.boxes.hi[body, 1]  # Y is down: the body's underside is `clearance` above the road
        np.testing.assert_allclose(underside, car.clearance, atol=1e-9)
        assert np.all(-world.boxes.lo[body, 1] >= car.height[0] - 1e-9)
        # bumper to bumper: the gap of the config
        z0 = np.sort(world.boxes.lo[body, 2])
        ends = world.boxes.hi[body, 2][np.argsort(world.boxes.lo[body, 2])]
        np.testing.assert_allclose(z0[1:] - ends[:-1], 2.0, atol=1e-9)

    def test_vehicle_ground_truth_is_height_over_depth_and_the_road_shows_under_a_truck(self):
        world = _queue_world(mix=(0.0, 0.0, 1.0, 0.0))
        cam = _camera()
        frame = render_frame(world, camera_pose(world, cam, 0), cam.K, 160, 80, RenderSettings())
        assert frame.vehicle.any() and not np.any(frame.vehicle & frame.road)
        v = frame.vehicle
        assert frame.height[v].max() > 3.0  # a truck's rear, up to its roof
        # the truck's rear face at the queue start: 8 m ahead of a level camera on a flat road,
        # so its z-depth is 8 and a pixel row v sits (v - cy) / fy * 8 below the camera centre
        rear = v & (np.abs(frame.depth - 8.0) < 1e-3)
        assert rear.sum() > 50
        rows = np.nonzero(rear)[0].astype(float)
        np.testing.assert_allclose(frame.height[rear], cam.height - (rows - cam.cy) / cam.fy * 8.0, atol=1e-3)
        assert frame.height[rear].min() >= TRUCK_CLEARANCE - 0.02  # the body starts above the road
        # under the body (between its wheels) the ray reaches the road again
        below = (frame.road & (frame.depth > 8.0) & (frame.depth < 8.0 + 9.0)).sum()
        assert below > 0

    def test_shadow_darkens_the_road_under_a_vehicle_and_nowhere_far_from_it(self):
        world = _queue_world()
        body = world.boxes.kind == CAR
        lo, hi = world.boxes.lo[body][0], world.boxes.hi[body][0]
        centre = np.array([(lo[0] + hi[0]) / 2]), np.array([(lo[2] + hi[2]) / 2])
        far = np.array([5.0]), np.array([(lo[2] + hi[2]) / 2])
        assert world._vehicle_shadow(*centre)[0] == pytest.approx(0.3)
        assert world._vehicle_shadow(*far)[0] == 1.0


TRUCK_CLEARANCE = VEHICLE_TYPES[2].clearance


class TestMovingQueue:
    def test_the_queue_moves_along_the_road_and_nothing_else_does(self):
        world = _queue_world(queue_speed=0.25, parked_prob=0.5)
        later = world.at_frame(8)
        queue = world._queue
        assert queue.any() and not queue.all()
        np.testing.assert_allclose(later.boxes.lo[queue, 2] - world.boxes.lo[queue, 2], 2.0)
        np.testing.assert_array_equal(later.boxes.lo[~queue], world.boxes.lo[~queue])
        # its shadows went with it (the queue is drawn first), the parked vehicles' stayed
        n = int((world.boxes.kind[queue] != WHEEL).sum())
        np.testing.assert_allclose(later._shadow_lo[:n, 2] - world._shadow_lo[:n, 2], 2.0)
        np.testing.assert_array_equal(later._shadow_lo[n:], world._shadow_lo[n:])
        assert world._shadow_lo.shape[0] > n
        assert world.at_frame(0).boxes.lo[queue, 2].tolist() == world.boxes.lo[queue, 2].tolist()

    def test_a_standing_queue_is_the_world_itself(self):
        world = _queue_world()
        assert world.at_frame(5) is world

    def test_a_queue_keeps_to_the_road_surface_on_a_grade(self):
        cfg = WorldConfig(layout=RoadLayout(camber=0.0, lanes_left=0), relief=ReliefConfig(grade=0.05, roughness=0.0),
                          structures=EMPTY, traffic=TrafficConfig(ego_queue_gap=(2.0, 2.0), lane_gap=None, queue_speed=1.0))
        world = RoadWorld(cfg, seed=1, z_min=-20, z_max=60, drive_end=0.0)
        later = world.at_frame(10)
        q = world._queue
        np.testing.assert_allclose(-(later.boxes.lo[q, 1] - world.boxes.lo[q, 1]), 0.05 * 10.0, atol=1e-6)


class TestWorldsWithoutTraffic:
    def test_adding_traffic_leaves_the_rest_of_the_world_as_it_was(self):
        dom = DOMAINS["kitti-like"]
        plain = RoadWorld(dom.world, seed=11, z_min=-50, z_max=100)
        busy = RoadWorld(replace(dom.world, traffic=TrafficConfig(ego_queue_gap=(2.0, 5.0))),
                         seed=11, z_min=-50, z_max=100)
        n = plain.boxes.kind.size
        assert busy.boxes.kind.size > n
        np.testing.assert_array_equal(busy.boxes.lo[:n], plain.boxes.lo)
        np.testing.assert_array_equal(busy.boxes.colour[:n], plain.boxes.colour)
        x, z = np.linspace(-5, 5, 11), np.linspace(0, 90, 11)
        np.testing.assert_array_equal(busy.elevation(x, z, True), plain.elevation(x, z, True))

    def test_the_older_cars_cast_no_shadow(self):
        world = RoadWorld(DOMAINS["urban-curbs"].world, seed=2, z_min=-20, z_max=80)
        assert np.any(world.boxes.kind == CAR)
        assert world._shadow_lo.shape[0] == 0


class TestConfigs:
    def test_parked_vehicles_twice_are_refused(self):
        with pytest.raises(ValueError, match="parked vehicles twice"):
            WorldConfig(structures=StructureConfig(parked_car_prob=0.3), traffic=TrafficConfig(parked_prob=0.3))


class TestDomains:
    def test_training_and_held_out_domains_split_the_registry(self):
        assert set(TRAINING_DOMAINS) | set(HELD_OUT_DOMAINS) == set(DOMAINS)
        assert not set(TRAINING_DOMAINS) & set(HELD_OUT_DOMAINS)
        assert {"low-pitched-bumpy", "high-wide-potholes", "queued-traffic"} <= set(HELD_OUT_DOMAINS)

    def test_queued_traffic_creeps_behind_vehicles_that_cover_much_of_the_road_ahead(self):
        dom = get_domain("queued-traffic")
        assert dom.camera.speed == pytest.approx(0.1)
        frames = render_clip(dom, 3, seed=999, width=160, height=48)
        lower = frames[0].vehicle[24:]
        assert lower.mean() > 0.2
        kinds = set(RoadWorld(dom.world, seed=999, z_min=-50, z_max=50, drive_end=0.0).boxes.kind.tolist())
        assert {CAR, TRUCK} <= kinds or {CAR, BUS} <= kinds
