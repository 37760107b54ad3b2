"""Fixtures of the synthetic-world tests: a flat, empty road world and a camera above it."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from adaptation.synthetic.camera import CameraConfig, camera_pose
from adaptation.synthetic.render import RenderSettings, SyntheticFrame, render_frame
from adaptation.synthetic.world import ReliefConfig, RoadLayout, RoadWorld, StructureConfig, WorldConfig

"""Not collected as a doctest module: with several test directories on the command line
(``pytest tests/models tests/adaptation``) pytest would import a second module named
``conftest`` and stop at "import file mismatch"."""

W, H = 96, 32


def _flat_world(relief: ReliefConfig | None = None) -> RoadWorld:
    cfg = WorldConfig(layout=RoadLayout(camber=0.0), relief=relief or ReliefConfig(),
                      structures=StructureConfig(building_prob=0.0, wall_prob=0.0, pole_spacing=None))
    return RoadWorld(cfg, seed=3, z_min=-20, z_max=60)


def _camera(cam_height: float = 1.5, pitch: float = 10.0, **kwargs) -> CameraConfig:
    return CameraConfig(fx=120.0, fy=120.0, cx=47.5, cy=15.5, ref_width=W, ref_height=H, height=cam_height,
                        pitch_deg=pitch, **kwargs)


def _render(world: RoadWorld, cam_height: float = 1.5, pitch: float = 10.0) -> SyntheticFrame:
    cam = _camera(cam_height, pitch)
    return render_frame(world, camera_pose(world, cam, 0), cam.K, W, H, RenderSettings())


@pytest.fixture
def flat_world() -> Callable[..., RoadWorld]:
    """``flat_world(relief=None)``: a road without camber, buildings, walls or poles."""
    return _flat_world


@pytest.fixture
def rig() -> Callable[..., CameraConfig]:
    """``rig(cam_height=1.5, pitch=10.0, **more)``: a 96x32 camera (fx = fy = 120 px)."""
    return _camera


@pytest.fixture
def render_view() -> Callable[..., SyntheticFrame]:
    """``render_view(world, cam_height=1.5, pitch=10.0)``: frame 0 of :func:`rig` in ``world``."""
    return _render
