"""Fixtures shared by every test directory that talks to the service (tests/service,
tests/gfm_service): a rendered synthetic clip. This file also puts ``tests/`` on
``sys.path`` (pytest's rootdir-less conftest), so ``service_support`` and ``live_server``
import from any test directory.
"""

from __future__ import annotations

import pytest

from adaptation.synthetic.domains import render_clip
from service_support import H, W, SyntheticClip


@pytest.fixture(scope="session")
def synthetic_clip() -> SyntheticClip:
    """8 frames of the kitti-like domain at 128x64, with poses, intrinsics and mounting."""
    frames = render_clip("kitti-like", 8, seed=0, width=W, height=H)
    return SyntheticClip(
        images=[f.image for f in frames],
        poses=[f.pose.tolist() for f in frames],
        K=frames[0].K,
        camera_height=float(frames[0].camera_height),
        normal=[float(v) for v in frames[0].normal],
    )
