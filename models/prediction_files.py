"""A :class:`~models.predict.Prediction` on disk: arrays, pictures, a point cloud, a summary.

What ``gfm predict --out DIR`` writes (and what any script can write for a prediction)::

    gamma.npy depth.npy height.npy valid.npy   (H, W) float32 / bool, the prediction's arrays as is
    input.png                                  the image at the maps' size
    gamma.png depth.png height.png             colourised, with colour bars (models.visualize)
    points.ply                                 valid points within max_depth, coloured by the image
    summary.json                               camera, normal, plane fit, counts, file list

Example:
    >>> import tempfile, pathlib, numpy as np
    >>> from models.camera import PinholeCamera
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> from models.predict import predict
    >>> cam = PinholeCamera.from_matrix([[60.0, 0, 31.5], [0, 60.0, 15.5], [0, 0, 1]], 64, 32, 1.5)
    >>> p = predict(GfM(GfMConfig(encoder="lite-mono-8m", width=64, height=32)), np.zeros((32, 64, 3), np.uint8), cam)
    >>> out = save_prediction(pathlib.Path(tempfile.mkdtemp()), np.zeros((32, 64, 3), np.uint8), p)
    >>> sorted(out["files"])[:3]
    ['depth.npy', 'depth.png', 'gamma.npy']
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from models.images import resize_rgb
from models.predict import Prediction
from models.ransac import pixel_points
from models.visualize import DEPTH_STYLE, GAMMA_STYLE, HEIGHT_STYLE, save_map_png, write_ply

__all__ = ["save_prediction"]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = float(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))
    return math.degrees(math.acos(cos))


def save_prediction(out: Path, image: np.ndarray, pred: Prediction, *, max_depth: float = 80.0,
                    normal_ref: np.ndarray | None = None, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write ``pred`` to directory ``out`` (created) and return the summary written.

    Args:
        out: output directory.
        image: ``(H0, W0, 3)`` uint8 RGB the prediction was made from (resized to the maps).
        pred: the prediction.
        max_depth: depth colour-map maximum and farthest point in ``points.ply`` (m).
        normal_ref: optional ``(3,)`` mounting normal; the summary reports the angle to it.
        extra: more entries for ``summary.json`` (the CLI adds the image path and model).
    """
    out.mkdir(parents=True, exist_ok=True)
    width, height = pred.camera.size
    rgb = resize_rgb(image, width, height)
    for name in ("gamma", "depth", "height", "valid"):
        np.save(out / f"{name}.npy", getattr(pred, name))
    cv2.imwrite(str(out / "input.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    save_map_png(out / "gamma.png", pred.gamma, GAMMA_STYLE, pred.scene)  # grey on a static mask only
    save_map_png(out / "depth.png", pred.depth, replace(DEPTH_STYLE, vmax=max_depth), pred.valid)
    save_map_png(out / "height.png", pred.height, HEIGHT_STYLE, pred.valid)
    keep = pred.valid & (np.nan_to_num(pred.depth, nan=np.inf) <= max_depth)
    write_ply(out / "points.ply", pixel_points(np.nan_to_num(pred.depth), pred.camera.K)[keep], rgb[keep])
    summary: dict[str, Any] = {
        **(extra or {}),
        "model_size": list(pred.model_size),
        "output_size": [width, height],
        "intrinsics": pred.camera.K.tolist(),
        "camera_height": pred.camera_height,
        "gamma_path": pred.gamma_path.value,
        "normal": [float(v) for v in pred.normal],
        "valid_fraction": float(pred.valid.mean()),
        "invalid_pixels": "depth and height are NaN where valid is false",
        "points": int(keep.sum()),
        "ply_max_depth": max_depth,
    }
    if normal_ref is not None:
        summary["normal_ref"] = [float(v) for v in normal_ref]
        summary["normal_angle_to_ref_deg"] = _angle_deg(pred.normal, np.asarray(normal_ref, dtype=np.float64))
    if pred.plane is not None:
        summary["plane"] = pred.plane.to_dict()
    summary["files"] = sorted(p.name for p in out.iterdir() if p.name != "summary.json") + ["summary.json"]
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary
