"""Procedural synthetic road world with exact ground truth (gamma, depth, height, normal)."""

from adaptation.synthetic.camera import CameraConfig, CameraPose, camera_pose
from adaptation.synthetic.domains import (
    DOMAINS,
    GAMMA_RANGES,
    HELD_OUT_DOMAINS,
    TRAINING_DOMAINS,
    DomainConfig,
    cached_domain_clip,
    get_domain,
    iter_clip,
    render_clip,
    render_fingerprint,
    write_domain_clip,
)
from adaptation.synthetic.render import RenderSettings, SyntheticFrame, render_frame
from adaptation.synthetic.world import (
    Appearance,
    ReliefConfig,
    RoadLayout,
    RoadWorld,
    StructureConfig,
    TrafficConfig,
    VehicleType,
    WorldConfig,
)

__all__ = [
    "Appearance",
    "CameraConfig",
    "CameraPose",
    "DOMAINS",
    "DomainConfig",
    "GAMMA_RANGES",
    "HELD_OUT_DOMAINS",
    "ReliefConfig",
    "RenderSettings",
    "RoadLayout",
    "RoadWorld",
    "StructureConfig",
    "SyntheticFrame",
    "TRAINING_DOMAINS",
    "TrafficConfig",
    "VehicleType",
    "WorldConfig",
    "cached_domain_clip",
    "camera_pose",
    "get_domain",
    "iter_clip",
    "render_clip",
    "render_fingerprint",
    "render_frame",
    "write_domain_clip",
]
