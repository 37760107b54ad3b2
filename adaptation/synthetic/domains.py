"""Named synthetic domains (camera rig + road world) and clip rendering.

A domain is data: a frozen DomainConfig. ``DOMAINS`` maps names to configs; hold some
out of base training to test adaptation to an unseen camera/road.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from collections.abc import Callable, Iterator
from typing import Literal

import numpy as np

from adaptation.data.clips import write_clip
from models.camera import mounting_normal, scale_intrinsics
from adaptation.synthetic.camera import CameraConfig, camera_pose
from adaptation.synthetic.render import RenderSettings, SyntheticFrame, render_frame
from adaptation.synthetic.world import (Appearance, ReliefConfig, RoadLayout, RoadWorld, StructureConfig,
                                        TrafficConfig, WorldConfig)
from models.gamma_map import KITTI_RANGE, LOW_PITCHED_RANGE

GAMMA_RANGES = {"kitti": KITTI_RANGE, "low-pitched": LOW_PITCHED_RANGE}


@dataclass(frozen=True)
class DomainConfig:
    """A synthetic domain.

    Attributes:
        name: registry name.
        camera: camera rig and motion.
        world: road world description.
        gamma_range: which models.gamma_map preset fits ("kitti" = [-0.1, 5.0],
            "low-pitched" = [-0.5, 2.0]).
        description: one line for humans.
        render: renderer settings (noise etc.).
    """

    name: str
    camera: CameraConfig
    world: WorldConfig
    gamma_range: Literal["kitti", "low-pitched"]
    description: str = ""
    render: RenderSettings = field(default_factory=RenderSettings)


def _kitti_camera() -> CameraConfig:
    # KITTI raw colour camera: fx ~ 721.5 at 1242x375.
    return CameraConfig(fx=721.5, fy=721.5, cx=609.6, cy=172.9, ref_width=1242, ref_height=375,
                        height=1.65, pitch_deg=0.0, speed=1.0, suspension_amp_deg=0.15, suspension_period=9.0)


DOMAINS: dict[str, DomainConfig] = {
    d.name: d
    for d in (
        DomainConfig(
            name="kitti-like",
            camera=_kitti_camera(),
            world=WorldConfig(
                layout=RoadLayout(lanes_left=1, camber=0.01, sidewalk_width=2.0, curb_height=0.12),
                relief=ReliefConfig(bump_spacing=(60.0, 120.0), bump_height=(0.04, 0.08), pothole_prob=0.04,
                                    pothole_depth=(0.02, 0.05), roughness=0.002),
                structures=StructureConfig(building_prob=0.45, parked_car_prob=0.25, traffic_spacing=(25.0, 60.0)),
            ),
            gamma_range="kitti",
            description="level KITTI camera at 1.65 m, residential street, mild relief",
        ),
        DomainConfig(
            name="low-pitched-bumpy",
            camera=CameraConfig(fx=430.0, fy=430.0, cx=319.5, cy=95.5, ref_width=640, ref_height=192,
                                height=0.9, pitch_deg=12.0, speed=0.6, suspension_amp_deg=0.4, suspension_period=7.0),
            world=WorldConfig(
                layout=RoadLayout(lanes_left=1, camber=0.015, sidewalk_width=0.0),
                relief=ReliefConfig(bump_spacing=(6.0, 14.0), bump_height=(0.05, 0.15), bump_length=(0.35, 0.9),
                                    pothole_prob=0.05, roughness=0.004),
                structures=StructureConfig(building_prob=0.2, wall_prob=0.4, traffic_spacing=(30.0, 70.0)),
                appearance=Appearance(asphalt=(0.30, 0.30, 0.31), sun=(-0.4, -0.85, 0.3)),
            ),
            gamma_range="low-pitched",
            description="RSRD-like camera 0.9 m high pitched 12 deg down, many speed bumps",
        ),
        DomainConfig(
            name="high-wide-potholes",
            camera=CameraConfig(fx=260.0, fy=260.0, cx=319.5, cy=90.0, ref_width=640, ref_height=192,
                                height=2.5, pitch_deg=6.0, speed=1.2, suspension_amp_deg=0.2, suspension_period=15.0),
            world=WorldConfig(
                layout=RoadLayout(lanes_left=1, lanes_right=1, camber=0.02, sidewalk_width=0.0),
                relief=ReliefConfig(pothole_prob=0.35, pothole_depth=(0.04, 0.12), pothole_radius=(0.3, 0.9),
                                    roughness=0.005),
                structures=StructureConfig(building_prob=0.25, wall_prob=0.3, traffic_spacing=(40.0, 90.0)),
                appearance=Appearance(asphalt=(0.36, 0.35, 0.33), asphalt_contrast=0.4),
            ),
            gamma_range="kitti",
            description="truck/bus camera 2.5 m high, wide angle, worn road with potholes",
        ),
        DomainConfig(
            name="urban-curbs",
            camera=CameraConfig(fx=450.0, fy=450.0, cx=321.0, cy=98.0, ref_width=640, ref_height=192,
                                height=1.4, pitch_deg=2.0, roll_deg=0.5, speed=0.8, suspension_amp_deg=0.2),
            world=WorldConfig(
                layout=RoadLayout(lane_width=3.2, lanes_left=1, camber=0.02, sidewalk_width=3.0, curb_height=0.15,
                                  parking_lane=2.2),
                relief=ReliefConfig(bump_spacing=(40.0, 80.0), bump_length=(3.0, 4.0), bump_height=(0.07, 0.1),
                                    pothole_prob=0.03, roughness=0.002),
                structures=StructureConfig(building_prob=0.85, building_height=(8.0, 20.0), setback=0.0,
                                           pole_spacing=(15.0, 30.0), parked_car_prob=0.6, traffic_spacing=(15.0, 40.0)),
                appearance=Appearance(sun=(0.6, -0.7, 0.2), ambient=0.45),
            ),
            gamma_range="kitti",
            description="city street, curbs and sidewalks, parked cars, buildings, speed humps",
        ),
        DomainConfig(
            name="suburban-slopes",
            camera=CameraConfig(fx=380.0, fy=380.0, cx=318.0, cy=100.0, ref_width=640, ref_height=192,
                                height=1.5, pitch_deg=1.0, speed=1.1, suspension_amp_deg=0.25, suspension_period=11.0),
            world=WorldConfig(
                layout=RoadLayout(lanes_left=1, camber=0.025, sidewalk_width=1.5, curb_height=0.1),
                relief=ReliefConfig(bump_spacing=(50.0, 100.0), bump_height=(0.06, 0.1), roughness=0.003,
                                    grade=0.02, grade_change_spacing=(40.0, 90.0), grade_change=0.05),
                structures=StructureConfig(building_prob=0.35, building_height=(4.0, 8.0), setback=4.0,
                                           parked_car_prob=0.15),
                appearance=Appearance(asphalt=(0.28, 0.28, 0.3), sun=(-0.2, -0.9, -0.3)),
            ),
            gamma_range="kitti",
            description="hilly suburb: grade changes, strong camber, occasional bumps",
        ),
        DomainConfig(
            name="rural-rough-pitched",
            camera=CameraConfig(fx=500.0, fy=500.0, cx=320.0, cy=96.0, ref_width=640, ref_height=192,
                                height=1.1, pitch_deg=8.0, roll_deg=-0.8, speed=0.9, suspension_amp_deg=0.5,
                                suspension_period=6.0),
            world=WorldConfig(
                layout=RoadLayout(lane_width=3.0, lanes_left=1, camber=0.02, sidewalk_width=0.0),
                relief=ReliefConfig(bump_spacing=(15.0, 35.0), bump_height=(0.05, 0.12), pothole_prob=0.15,
                                    roughness=0.006, grade=-0.01, grade_change_spacing=(60.0, 120.0)),
                structures=StructureConfig(building_prob=0.1, wall_prob=0.5, pole_spacing=(30.0, 50.0)),
                appearance=Appearance(asphalt=(0.38, 0.37, 0.35), asphalt_contrast=0.45, ambient=0.3),
            ),
            gamma_range="low-pitched",
            description="rural lane, camera 1.1 m pitched 8 deg down, rough, bumps and potholes",
        ),
        DomainConfig(
            name="urban-traffic",
            camera=CameraConfig(fx=420.0, fy=420.0, cx=318.0, cy=97.0, ref_width=640, ref_height=192,
                                height=1.5, pitch_deg=1.5, speed=0.7, suspension_amp_deg=0.2),
            world=WorldConfig(
                layout=RoadLayout(lane_width=3.3, lanes_left=1, camber=0.02, sidewalk_width=2.5, curb_height=0.14,
                                  parking_lane=2.2),
                relief=ReliefConfig(bump_spacing=(50.0, 100.0), bump_height=(0.05, 0.09), roughness=0.002),
                structures=StructureConfig(building_prob=0.8, building_height=(6.0, 18.0), setback=0.0,
                                           pole_spacing=(15.0, 35.0)),
                appearance=Appearance(sun=(0.3, -0.8, 0.5), ambient=0.4),
                traffic=TrafficConfig(ego_queue_gap=(1.5, 10.0), lane_gap=(2.0, 15.0), parked_prob=0.6),
            ),
            gamma_range="kitti",
            description="city street in traffic: a queue ahead, vans, trucks and buses passing and parked",
        ),
        DomainConfig(
            name="arterial-trucks",
            camera=replace(_kitti_camera(), height=1.7, pitch_deg=0.5, speed=1.3),
            world=WorldConfig(
                layout=RoadLayout(lane_width=3.6, lanes_left=2, lanes_right=1, camber=0.015, sidewalk_width=0.0),
                relief=ReliefConfig(pothole_prob=0.02, pothole_depth=(0.02, 0.05), roughness=0.002,
                                    grade_change_spacing=(80.0, 160.0), grade_change=0.02),
                structures=StructureConfig(building_prob=0.2, wall_prob=0.4, setback=3.0),
                traffic=TrafficConfig(mix=(0.35, 0.2, 0.3, 0.15), ego_queue_gap=(4.0, 30.0),
                                      ego_queue_start=(8.0, 40.0), lane_gap=(3.0, 30.0)),
            ),
            gamma_range="kitti",
            description="multi-lane arterial road with trucks and buses ahead and alongside",
        ),
        DomainConfig(
            name="queued-traffic",
            camera=CameraConfig(fx=400.0, fy=400.0, cx=320.0, cy=100.0, ref_width=640, ref_height=192,
                                height=1.3, pitch_deg=3.0, speed=0.1, suspension_amp_deg=0.1, suspension_period=20.0),
            world=WorldConfig(
                layout=RoadLayout(lane_width=3.2, lanes_left=2, camber=0.01, sidewalk_width=2.0, curb_height=0.13),
                relief=ReliefConfig(pothole_prob=0.03, pothole_depth=(0.02, 0.05), roughness=0.003),
                structures=StructureConfig(building_prob=0.6, building_height=(5.0, 15.0), setback=1.0),
                appearance=Appearance(asphalt=(0.31, 0.31, 0.32), sun=(-0.5, -0.75, 0.3), ambient=0.45),
                traffic=TrafficConfig(mix=(0.4, 0.25, 0.25, 0.1), ego_queue_gap=(1.0, 3.0),
                                      ego_queue_start=(2.0, 6.0), lane_gap=(1.0, 4.0), queue_speed=0.08),
            ),
            gamma_range="kitti",
            description="slow queued traffic: creeping at 1 m/s (0.1 m a frame) behind vans and trucks that move too",
        ),
    )
}

TRAINING_DOMAINS = ("kitti-like", "urban-curbs", "suburban-slopes", "rural-rough-pitched", "urban-traffic",
                    "arterial-trucks")
"""Domains base training renders (world seeds 1000+); every other domain is held out."""

HELD_OUT_DOMAINS = tuple(name for name in DOMAINS if name not in TRAINING_DOMAINS)
"""Domains no base model has seen: a new camera and road for adaptation, and the base's transfer test."""


def get_domain(domain: str | DomainConfig) -> DomainConfig:
    """Look a domain up by name (or pass a DomainConfig through). ``name@speed`` is that domain's
    drive at ``speed`` metres a frame (``kitti-like@0.1``: 1 m/s at 10 fps, a car creeping in a
    queue)."""
    if isinstance(domain, DomainConfig):
        return domain
    name, _, speed = domain.partition("@")
    if name not in DOMAINS:
        raise KeyError(f"unknown synthetic domain {name!r}; known: {sorted(DOMAINS)}")
    if not speed:
        return DOMAINS[name]
    dom = DOMAINS[name]
    return replace(dom, name=domain, camera=replace(dom.camera, speed=float(speed)))


def iter_clip(domain: str | DomainConfig, n_frames: int, seed: int, width: int = 640, height: int = 192,
              settings: RenderSettings | None = None, z_start: float = 0.0) -> Iterator[SyntheticFrame]:
    """Render a clip frame by frame (lazy).

    Args:
        domain: registry name or DomainConfig.
        n_frames: number of frames.
        seed: world seed (same seed, same clip).
        width, height: output size; the domain's intrinsics are scaled to it
            (pixel-centre convention of models.camera.scale_intrinsics).
        settings: renderer settings; default the domain's.
        z_start: where along the road the drive starts, metres.
    """
    dom = get_domain(domain)
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    cam = dom.camera
    drive_end = z_start + (n_frames - 1) * cam.speed
    world = RoadWorld(dom.world, seed, z_min=z_start - 50.0, z_max=drive_end + cam.speed + 50.0, drive_end=drive_end)
    K = scale_intrinsics(cam.K, (cam.ref_width, cam.ref_height), (width, height))
    s = settings if settings is not None else dom.render
    phase = float(np.random.default_rng(seed).uniform(0, 2 * np.pi))
    noise_rng = np.random.default_rng([seed, 1])
    for i in range(n_frames):
        pose = camera_pose(world, cam, i, z_start=z_start, phase=phase)
        yield render_frame(world.at_frame(i), pose, K, width, height, s, index=i, rng=noise_rng)


def render_clip(domain: str | DomainConfig, n_frames: int, seed: int, width: int = 640, height: int = 192,
                settings: RenderSettings | None = None, z_start: float = 0.0) -> list[SyntheticFrame]:
    """Render a whole clip; see iter_clip."""
    return list(iter_clip(domain, n_frames, seed, width, height, settings, z_start))



def write_domain_clip(path: str | Path, domain: str | DomainConfig, n_frames: int, seed: int, width: int = 640,
                      height: int = 192, settings: RenderSettings | None = None, overwrite: bool = False,
                      progress: Callable[[int, int], None] | None = None) -> Path:
    """Render a clip and store it in the gfm clip format with ground truth and full metadata.

    The clip records the domain's mounting pitch/roll, the reference normal they imply
    (models.camera.mounting_normal, no suspension motion), the gamma range preset,
    the per-frame poses and a provenance block (generator, domain, seed, size).

    Args:
        path: clip directory to create.
        domain: registry name or DomainConfig.
        n_frames: number of frames (>= 3).
        seed: world seed (same seed, same clip).
        width, height: output size (px); intrinsics are scaled to it.
        settings: renderer settings; default the domain's.
        overwrite: replace an existing directory.
        progress: called as ``progress(done, n_frames)`` after each rendered frame.

    Return:
        the clip directory.
    """
    dom = get_domain(domain)
    frames = []
    for frame in iter_clip(dom, n_frames, seed, width, height, settings):
        frames.append(frame)
        if progress is not None:
            progress(len(frames), n_frames)
    cam = dom.camera
    n_ref = mounting_normal(cam.pitch_deg, cam.roll_deg)
    rng = GAMMA_RANGES[dom.gamma_range]
    return write_clip(path, frames, normal_ref=n_ref, pitch_deg=cam.pitch_deg, roll_deg=cam.roll_deg,
                      gamma_range=(rng.min, rng.max), domain=dom.name,
                      provenance={"generator": "adaptation.synthetic", "domain": dom.name, "seed": int(seed),
                                  "width": width, "height": height, "speed_m_per_frame": cam.speed,
                                  "render_fingerprint": render_fingerprint(dom, settings)},
                      overwrite=overwrite)


def _is_docstring(node: ast.stmt) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def _is_export_list(node: ast.stmt) -> bool:
    targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
    return any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets)


def code_digest(source: str) -> str:
    """sha256 of what a module's source *does*: its syntax tree without comments, docstrings and
    ``__all__``, so a reworded docstring or a reordered export list keeps every cached render
    (each such edit used to re-render the 1000-frame drives, 14 minutes, to identical frames)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            node.body = [n for n in node.body[:1] if not _is_docstring(n)] + node.body[1:] or [ast.Pass()]
    tree.body = [n for n in tree.body if not _is_export_list(n)]
    return hashlib.sha256(ast.dump(tree).encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def _package_digest() -> str:
    h = hashlib.sha256()
    for source in sorted(Path(__file__).parent.glob("*.py")):
        h.update(source.name.encode() + b"\0" + code_digest(source.read_text()).encode())
    return h.hexdigest()


def render_fingerprint(domain: str | DomainConfig, settings: RenderSettings | None = None) -> str:
    """What a rendered clip depends on besides its seed, size and length: the synthetic world's
    code (every module of this package, by :func:`code_digest`) and the domain and renderer settings it was rendered
    with. 16 hex digits; a cached render whose fingerprint differs is out of date."""
    h = hashlib.sha256(_package_digest().encode())
    h.update(repr(get_domain(domain)).encode())
    h.update(repr(settings).encode())
    return h.hexdigest()[:16]


def cached_domain_clip(path: str | Path, domain: str | DomainConfig, n_frames: int, seed: int, width: int = 640,
                       height: int = 192) -> Path:
    """:func:`write_domain_clip` unless ``path`` already holds this render, made by the same code
    (:func:`render_fingerprint`), seed, size and length; a render left by older code is
    replaced, so a benchmark never scores a world that is no longer the one the code describes."""
    path = Path(path)
    try:
        meta = json.loads((path / "clip.json").read_text())
        made = meta.get("provenance") or {}
        current = (made.get("render_fingerprint") == render_fingerprint(domain) and made.get("seed") == int(seed)
                   and (meta.get("width"), meta.get("height"), meta.get("n_frames")) == (width, height, n_frames))
    except (OSError, ValueError, AttributeError):
        current = False
    if current:
        return path
    return write_domain_clip(path, domain, n_frames, seed, width=width, height=height, overwrite=path.exists())
