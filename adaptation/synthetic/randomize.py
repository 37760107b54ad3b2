"""Domain randomisation for base training: the same road world under other light, asphalt
and a slightly different rig, so the base learns the road's geometry rather than one
renderer's look (sim-to-real).

Rig changes are kept small (height x0.9-1.15, pitch and roll within 1.5 and 1 degree, focal
length x0.85-1.2) so the held-out rigs (a 0.9 m camera pitched 12 degrees, a 2.5 m wide-angle
one) stay unseen.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from adaptation.synthetic.domains import DomainConfig
from adaptation.synthetic.world import Appearance


def _sun(rng: np.random.Generator) -> tuple[float, float, float]:
    elevation = np.deg2rad(rng.uniform(15.0, 75.0))
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    # World Y is down: a sun above the horizon has a negative Y component.
    return (float(np.cos(elevation) * np.sin(azimuth)), float(-np.sin(elevation)), float(np.cos(elevation) * np.cos(azimuth)))


def random_appearance(rng: np.random.Generator) -> Appearance:
    """Light, asphalt and sky drawn at random (overcast to low sun, fresh to worn asphalt)."""
    grey = rng.uniform(0.2, 0.45)
    tint = 1.0 + rng.uniform(-0.05, 0.05, size=3)
    sky_top = np.clip(np.array([0.45, 0.62, 0.9]) * rng.uniform(0.7, 1.1) + rng.uniform(-0.1, 0.1, size=3), 0.1, 1.0)
    horizon = np.clip(np.array([0.82, 0.87, 0.93]) * rng.uniform(0.75, 1.05), 0.2, 1.0)
    return Appearance(
        asphalt=tuple(float(c) for c in np.clip(grey * tint, 0.05, 0.9)),
        asphalt_contrast=float(rng.uniform(0.2, 0.5)),
        marking=tuple(float(c) for c in np.full(3, rng.uniform(0.6, 0.9)) * (1.0 + rng.uniform(-0.05, 0.05, size=3))),
        sun=_sun(rng),
        ambient=float(rng.uniform(0.25, 0.6)),
        sky_top=tuple(float(c) for c in sky_top),
        sky_horizon=tuple(float(c) for c in horizon),
        haze_distance=float(rng.uniform(150.0, 800.0)),
        exposure=float(rng.uniform(0.75, 1.25)),
    )


def randomized_domain(domain: DomainConfig, rng: np.random.Generator, rig: bool = True) -> DomainConfig:
    """``domain`` with a random appearance and, with ``rig``, a slightly perturbed rig (same
    road layout, relief, structures and traffic; same gamma range)."""
    cam = domain.camera
    # the rig is drawn even when it is kept, so a clip's appearance is the same with rig=True or False
    focal = rng.uniform(0.85, 1.2)
    perturbed = replace(cam, fx=cam.fx * focal, fy=cam.fy * focal, height=cam.height * rng.uniform(0.9, 1.15),
                        pitch_deg=cam.pitch_deg + rng.uniform(-1.5, 1.5), roll_deg=cam.roll_deg + rng.uniform(-1.0, 1.0))
    world = replace(domain.world, appearance=random_appearance(rng))
    return replace(domain, name=f"{domain.name}~random", camera=perturbed if rig else cam, world=world)
