"""Helpers shared by the service tests (synthetic clips, archives, settings, checks).

Kept apart from ``conftest.py`` under a unique module name, so that test files can import
them without clashing with other directories' conftest modules.
"""

from __future__ import annotations

import io
import json
import math
import tarfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch

from gfm_service.schemas.cameras import Intrinsics
from gfm_service.settings import Settings
from models.camera import PinholeCamera
from models.geometry import pixel_rays

W, H = 128, 64


@dataclass(frozen=True)
class SyntheticClip:
    images: list[np.ndarray]  # (H, W, 3) uint8 RGB
    poses: list[list[list[float]]]
    K: np.ndarray
    camera_height: float
    normal: list[float]

    def camera_body(self) -> dict:
        return camera_body(self.K, W, H, self.camera_height, {"normal": self.normal})


def camera_body(K: np.ndarray, width: int, height: int, camera_height: float, mounting: dict | None = None) -> dict:
    """The body of ``PUT /v1/cameras/{id}`` for intrinsics ``K`` stated at ``width x height``,
    through the schema's own conversion (``Intrinsics.from_camera``); a level mounting by default."""
    intrinsics = Intrinsics.from_camera(PinholeCamera.from_matrix(K, width, height, camera_height))
    return {"intrinsics": intrinsics.model_dump(), "camera_height": float(camera_height),
            "mounting": mounting if mounting is not None else {"pitch_deg": 0.0, "roll_deg": 0.0}}


def png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def zip_bytes(images: list[np.ndarray], poses: list | None = None, names: list[str] | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for i, img in enumerate(images):
            z.writestr(names[i] if names else f"{i:04d}.png", png(img))
        if poses is not None:
            z.writestr("poses.json", json.dumps(poses))
    return buf.getvalue()


def tar_bytes(images: list[np.ndarray], names: list[str] | None = None) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as t:
        for i, img in enumerate(images):
            data = png(img)
            info = tarfile.TarInfo(names[i] if names else f"{i:04d}.png")
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
    return buf.getvalue()


class StoreBackend(Protocol):
    def overrides(self, data_dir: Path) -> dict[str, object]: ...


RELAXED_GATE = dict(gate_margin=-1.0, gate_max_normal_deg=180.0, gate_height_tolerance=1000.0,
                    gate_plane_normal_tolerance_deg=90.0, gate_max_road_gamma_gradient=1e6, gate_canary=False,
                    gate_reference_margin=math.inf)
"""Settings that let every finite candidate through the gate: for tests of the job machinery on
clips too small or steps too few for a real gain (the gate itself is tested in tests/adaptation)."""


def make_settings(data_dir: Path, backend: StoreBackend | None = None, **overrides: object) -> Settings:
    """Fast test settings; ``backend`` (the ``backend`` fixture) selects the database and blob store."""
    base = dict(data_dir=data_dir, model_width=W, model_height=H, api_torch_threads=1, worker_torch_threads=1,
                log_json=False)
    store = {} if backend is None else backend.overrides(data_dir)
    return Settings(**{**base, **store, **overrides})


def assert_error(r, status: int, code: str | None = None) -> dict:  # noqa: ANN001
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message"}, body
    if code is not None:
        assert body["error"]["code"] == code, body
    return body["error"]


def check_closed_forms(meta: dict, maps: dict[str, np.ndarray]) -> None:
    """Maps obey ``depth = h_c / (gamma - n.r)`` and ``height = gamma depth`` where valid, for the
    normal and the intrinsics (at the output size) that the response names; depth and height are
    NaN where not valid (the one rule of ``models.predict``)."""
    intr = meta["intrinsics"]
    K = torch.tensor([[[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1.0]]], dtype=torch.float64)
    rays = pixel_rays(K, meta["height"], meta["width"])[0].numpy()  # (3, H, W)
    n_dot_r = np.einsum("c,chw->hw", np.asarray(meta["normal"]), rays)
    gamma, depth, height = (maps[k].astype(np.float64) for k in ("gamma", "depth", "height"))
    valid = maps["valid"].astype(bool)
    for m in (gamma, depth, height):
        assert m.shape == (meta["height"], meta["width"])
    assert valid.any() and np.isfinite(gamma).all()
    assert np.isfinite(depth[valid]).all() and np.isnan(depth[~valid]).all() and np.isnan(height[~valid]).all()
    expected = meta["camera_height"] / (gamma - n_dot_r)
    np.testing.assert_allclose(depth[valid], expected[valid], rtol=2e-4)
    np.testing.assert_array_equal(maps["height"], maps["gamma"] * maps["depth"])
