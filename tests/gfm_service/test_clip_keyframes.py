"""A clip of a camera creeping in traffic is accepted at upload: the service counts its moving
triplets over the keyframes, as the worker builds them (frame by frame it is a 422 static_clip)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from adaptation.synthetic.domains import render_clip
from adaptation.triplets import MotionConfig, StaticClipError, require_motion
from gfm_service.app import create_app
from service_support import camera_body, make_settings, zip_bytes


def test_a_creeping_clip_is_accepted_with_its_keyframe_triplets(tmp_path: Path) -> None:
    frames = render_clip("kitti-like@0.1", 31, seed=0)  # the clip of tests/adaptation/test_keyframes.py
    images, poses = [f.image for f in frames], np.stack([f.pose for f in frames])
    with pytest.raises(StaticClipError):  # frame by frame: static
        require_motion(images, poses, MotionConfig(), keyframes=None)
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings, start_runner=False)) as client:
        body = camera_body(frames[0].K, 640, 192, frames[0].camera_height)
        assert client.put("/v1/cameras/cam", json=body).status_code == 201
        r = client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(images, poses.tolist()))},
                        data={"camera_id": "cam"})
        assert r.status_code == 201, r.text
        assert r.json()["clip"]["moving_triplets"] == len(require_motion(images, poses, MotionConfig()))
        assert r.json()["clip"]["moving_triplets"] >= 2
