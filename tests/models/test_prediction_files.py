"""models/prediction_files.py: what save_prediction writes, and that the summary tells the truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from models.camera import PinholeCamera, mounting_normal
from models.images import resize_rgb
from models.predict import GammaPath, Prediction, PredictTimings
from models.prediction_files import save_prediction
from models.ransac import PlaneFit, pixel_points

W, H = 16, 8
FILES = ["depth.npy", "depth.png", "gamma.npy", "gamma.png", "height.npy", "height.png", "input.png",
         "points.ply", "summary.json", "valid.npy"]


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    header, body = data.split(b"end_header\n", 1)
    count = int(header.split(b"element vertex ")[1].split(b"\n")[0])
    rows = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                      ("red", "u1"), ("green", "u1"), ("blue", "u1")], count=count)
    assert len(body) == rows.nbytes
    return np.stack([rows["x"], rows["y"], rows["z"]], 1), np.stack([rows["red"], rows["green"], rows["blue"]], 1)


def make_prediction(plane: PlaneFit | None = None) -> Prediction:
    camera = PinholeCamera.from_matrix([[20.0, 0.0, 7.5], [0.0, 20.0, 3.5], [0.0, 0.0, 1.0]], W, H, 1.4)
    depth = np.linspace(2.0, 120.0, H * W, dtype=np.float32).reshape(H, W)
    depth[:2] = np.nan  # the sky: no depth
    valid = np.isfinite(depth)
    gamma = np.full((H, W), 0.01, np.float32)
    return Prediction(gamma=gamma, depth=depth, height=gamma * depth, valid=valid,
                      normal=mounting_normal(2.0), camera=camera, gamma_path=GammaPath.DIRECT,
                      model_size=(64, 32), timings=PredictTimings(1.0, 2.0, 3.0), plane=plane)


@pytest.fixture
def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (2 * H, 2 * W, 3), dtype=np.uint8)


def test_writes_the_listed_files_and_the_arrays_as_is(tmp_path: Path, image: np.ndarray) -> None:
    pred = make_prediction()
    out = tmp_path / "new" / "dir"
    summary = save_prediction(out, image, pred)
    assert summary["files"] == [f for f in FILES if f != "summary.json"] + ["summary.json"]
    assert sorted(p.name for p in out.iterdir()) == FILES
    assert json.loads((out / "summary.json").read_text()) == summary
    for name in ("gamma", "depth", "height", "valid"):
        np.testing.assert_array_equal(np.load(out / f"{name}.npy"), getattr(pred, name))
    rgb = resize_rgb(image, W, H)
    np.testing.assert_array_equal(cv2.imread(str(out / "input.png"))[..., ::-1], rgb)  # written as BGR


def test_summary_counts_match_the_arrays(tmp_path: Path, image: np.ndarray) -> None:
    pred = make_prediction()
    summary = save_prediction(tmp_path, image, pred, max_depth=80.0, extra={"image": "frame.png"})
    keep = pred.valid & (np.nan_to_num(pred.depth, nan=np.inf) <= 80.0)
    assert 0 < keep.sum() < pred.valid.sum()  # the far pixels are valid but beyond max_depth
    assert summary["points"] == int(keep.sum())
    assert summary["valid_fraction"] == pytest.approx(pred.valid.mean()) == pytest.approx(0.75)
    assert summary["output_size"] == [W, H] and summary["model_size"] == [64, 32]
    assert summary["intrinsics"] == pred.camera.K.tolist() and summary["camera_height"] == 1.4
    assert summary["gamma_path"] == "direct" and summary["image"] == "frame.png"
    assert summary["normal"] == pytest.approx(list(pred.normal)) and "plane" not in summary
    assert "normal_ref" not in summary


def test_nan_depths_and_far_points_stay_out_of_the_point_cloud(tmp_path: Path, image: np.ndarray) -> None:
    pred = make_prediction()
    summary = save_prediction(tmp_path, image, pred, max_depth=60.0)
    points, colours = read_ply(tmp_path / "points.ply")
    assert len(points) == summary["points"] and np.isfinite(points).all()
    assert points[:, 2].max() <= 60.0 + 1e-4 and points[:, 2].min() > 0
    keep = pred.valid & (np.nan_to_num(pred.depth, nan=np.inf) <= 60.0)
    expected = pixel_points(np.nan_to_num(pred.depth), pred.camera.K)[keep]
    np.testing.assert_allclose(points, expected, rtol=1e-6)
    np.testing.assert_array_equal(colours, resize_rgb(image, W, H)[keep])


def test_reference_normal_and_plane_are_reported(tmp_path: Path, image: np.ndarray) -> None:
    plane = PlaneFit(normal=mounting_normal(3.0), camera_height=1.55, inliers=np.ones(5, bool), inlier_ratio=1.0)
    pred = make_prediction(plane)
    summary = save_prediction(tmp_path, image, pred, normal_ref=mounting_normal(0.0))
    assert summary["normal_angle_to_ref_deg"] == pytest.approx(2.0, abs=1e-6)
    assert summary["normal_ref"] == pytest.approx([0.0, -1.0, 0.0])
    assert summary["plane"]["camera_height"] == 1.55 and summary["camera_height"] == 1.55
    assert all(math.isfinite(v) for v in summary["normal"])
