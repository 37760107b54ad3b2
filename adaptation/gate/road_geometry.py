"""The road geometry of one network's held-out output: normal, RANSAC road plane, flatness; each a
median over the frames where it was measured."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from adaptation.batch import TripletBatch
from adaptation.gate.config import GateConfig
from models.checks import GeometryInputError
from models.geometry import depth_from_gamma
from models.ransac import fit_road_plane, pixel_points
from models.road_region import GATE_ROAD_REGION

__all__ = ["RoadGeometry", "road_geometry"]


@dataclass(frozen=True)
class RoadGeometry:
    """Each number the median over the held-out frames where it was measured (:func:`_robust`)."""

    normal_deg: float  # vs normal_ref
    height_ratio: float  # RANSAC plane's camera height / h_c
    plane_normal_deg: float  # RANSAC plane vs normal head
    gamma_gradient: float  # per frame: the median over ROI pixels
    road_points: int  # usable ROI points on a frame (median)
    measured_frames: int  # frames with a plane fit


def _gradient_step(width: int) -> int:
    """Half-baseline ``D`` (px) of the gamma gradients: ``W / 32`` (4 px at 128, 10 at 320), so
    that the statistic means the same at every input size and per-pixel prediction noise
    (which a 1-px difference turns into an apparent 7-degree tilt) averages out."""
    return max(1, round(width / 32))


def road_geometry(gamma: torch.Tensor, normal: torch.Tensor, batch: TripletBatch, cfg: GateConfig) -> RoadGeometry:
    """The geometric numbers of one network's held-out output (see the module docstring).

    Args:
        gamma: ``(B, 1, H, W)`` finite predicted gamma at the batch's size.
        normal: ``(B, 3)`` finite predicted normals (normalised here).
        batch: the held-out triplets (``K``, ``camera_height``, ``normal_ref``; pixels of its
            ``static_mask`` are not road, and the gradient keeps its step away from them).
        cfg: thresholds and RANSAC settings.
    """
    gamma = gamma.detach().float().cpu()
    n = F.normalize(normal.detach().float().cpu(), dim=-1)
    n_ref = batch.normal_ref.detach().float().cpu()
    K = batch.K.detach().float().cpu()
    h_c = batch.camera_height.detach().float().cpu()
    B, _, H, W = gamma.shape
    normal_deg = torch.rad2deg(torch.acos((n * n_ref).sum(-1).clamp(-1.0, 1.0)))
    depth = depth_from_gamma(gamma, K, n, h_c, max_depth=cfg.road_max_depth)
    roi = GATE_ROAD_REGION.mask(H, W)
    D = _gradient_step(W)
    interior = np.zeros((H, W), dtype=bool)
    interior[D:-D, D:-D] = True
    scene = batch.scene
    ratios, plane_degs, grads, counts = [], [], [], []
    for b in range(B):
        scene_b = None if scene is None else scene[b, 0].cpu().numpy()
        road = roi if scene_b is None else roi & scene_b
        d = depth.depth[b, 0].numpy().astype(np.float64)
        ok = road & depth.valid[b, 0].numpy()
        K_b = K[b].numpy().astype(np.float64)
        pts = pixel_points(d, K_b)[ok]
        counts.append(int(pts.shape[0]))
        if pts.shape[0] >= cfg.min_road_points:
            try:
                fit = fit_road_plane(pts, iterations=cfg.ransac_iterations,
                                     threshold=cfg.ransac_threshold * float(h_c[b]), seed=cfg.seed,
                                     up=n_ref[b].numpy().astype(np.float64))
                ratios.append(fit.camera_height / float(h_c[b]))
                cos = abs(float(fit.normal @ n[b].numpy().astype(np.float64)))
                plane_degs.append(math.degrees(math.acos(min(1.0, cos))))
            except GeometryInputError:
                ratios.append(math.nan)
                plane_degs.append(math.nan)
        else:
            ratios.append(math.nan)
            plane_degs.append(math.nan)
        g = gamma[b, 0].numpy().astype(np.float64)
        gu = np.zeros_like(g)
        gv = np.zeros_like(g)
        gu[:, D:-D] = np.abs(g[:, 2 * D:] - g[:, :-2 * D]) / (2 * D) * K_b[0, 0]
        gv[D:-D, :] = np.abs(g[2 * D:, :] - g[:-2 * D, :]) / (2 * D) * K_b[1, 1]
        sel = road & interior
        if scene_b is not None:  # no difference across the mask's edge
            sel &= cv2.erode(scene_b.astype(np.uint8), np.ones((2 * D + 1, 2 * D + 1), np.uint8)).astype(bool)
        grads.append(float(np.median(np.maximum(gu, gv)[sel])) if sel.any() else math.nan)
    return RoadGeometry(
        normal_deg=_robust(normal_deg.numpy().tolist()),
        height_ratio=_robust(ratios),
        plane_normal_deg=_robust(plane_degs),
        gamma_gradient=_robust(grads),
        road_points=int(np.median(counts)),
        measured_frames=int(np.isfinite(np.asarray(ratios)).sum()),
    )


def _robust(values: list[float]) -> float:
    """The median over the frames where a number was measured, NaN when fewer than half were:
    one frame with a truck, the bonnet or a hill crest in the ROI neither rejects a good candidate
    nor, alone, passes a bad one."""
    arr = np.asarray(values, dtype=np.float64)
    finite = arr[np.isfinite(arr)]
    return float(np.median(finite)) if finite.size and 2 * finite.size >= arr.size else math.nan
