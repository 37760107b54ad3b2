"""The canary: shipped synthetic frames with exact ground truth, scored through the one prediction
pipeline (the gate's last guard against collapse and gross forgetting)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from adaptation.evaluation.metrics import DEPTH_CAP, depth_metrics, evaluation_mask, gamma_metrics, mean_metrics
from models.camera import PinholeCamera
from models.geometry import DEFAULT_MAX_DEPTH
from models.predict import predict_batch
from models.runtime import TorchRuntime

__all__ = ["CANARY_PATH", "Canary", "canary_scores", "load_canary"]

CANARY_PATH = Path(__file__).resolve().parents[1] / "canary" / "canary.npz"
"""The shipped canary (``scripts/make_canary.py``)."""


@dataclass(frozen=True)
class Canary:
    """Synthetic frames with exact ground truth (see ``scripts/make_canary.py``).

    Attributes:
        images: ``(N, H, W, 3)`` uint8 RGB.
        gamma: ``(N, H, W)`` float32 ground-truth gamma (0 where not valid).
        depth: ``(N, H, W)`` float32 z-depth (m, 0 where not valid).
        valid: ``(N, H, W)`` bool.
        K: ``(N, 3, 3)`` intrinsics at ``(W, H)``.
        camera_height: ``(N,)`` m.
        normal: ``(N, 3)`` exact road normals (camera frame, up).
        domains: ``N`` synthetic domain names.
    """

    images: np.ndarray
    gamma: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    K: np.ndarray
    camera_height: np.ndarray
    normal: np.ndarray
    domains: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.images.shape[0])


@functools.lru_cache(maxsize=4)
def load_canary(path: str | Path | None = None) -> Canary:
    """The shipped canary (or the one at ``path``), cached.

    Raises:
        FileNotFoundError: if the file is missing (the package was installed without its data).
    """
    with np.load(Path(path) if path is not None else CANARY_PATH) as z:
        valid = z["valid"].astype(bool)
        return Canary(
            images=z["image"].astype(np.uint8),
            gamma=np.where(valid, z["gamma"].astype(np.float32), 0.0).astype(np.float32),
            depth=np.where(valid, z["depth"].astype(np.float32), 0.0).astype(np.float32),
            valid=valid,
            K=z["K"].astype(np.float64),
            camera_height=z["camera_height"].astype(np.float64),
            normal=z["normal"].astype(np.float64),
            domains=tuple(str(d) for d in z["domain"]),
        )


def canary_scores(model: torch.nn.Module, canary: Canary, size: tuple[int, int]) -> tuple[float, float]:
    """Mean over canary frames of gamma Abs Diff and metric depth Abs Rel (80 m cap), through the
    one prediction pipeline (:func:`models.predict.predict_batch`: one forward of every frame at
    ``size``, maps at the frames' size, depth in closed form) and scored as
    :mod:`adaptation.evaluation.evaluate` scores (a pixel left without depth counts as far).

    Args:
        model: GfM-like (``model(image) -> GfMOutput``, with a ``config``).
        canary: frames with ground truth.
        size: model input ``(width, height)``.

    Returns:
        ``(gamma_abs_diff, depth_abs_rel)``; NaN when the outputs are not finite.
    """
    H, W = canary.images.shape[1:3]
    cameras = [PinholeCamera(canary.K[i], W, H, float(canary.camera_height[i])) for i in range(len(canary))]
    predictions = predict_batch(TorchRuntime(model), list(canary.images), cameras, input_size=size,
                                output_sizes=[(W, H)] * len(canary))
    if not all(np.isfinite(p.gamma).all() and np.isfinite(p.normal).all() for p in predictions):
        return math.nan, math.nan
    gm, dm = [], []
    for i, p in enumerate(predictions):
        mask = evaluation_mask(canary.depth[i], canary.valid[i], max_depth=DEPTH_CAP)
        gm.append(gamma_metrics(p.gamma, canary.gamma[i], mask))
        dm.append(depth_metrics(np.where(p.valid, p.depth, DEFAULT_MAX_DEPTH), canary.depth[i], mask))
    return float(mean_metrics(gm).abs_diff), float(mean_metrics(dm).abs_rel)
