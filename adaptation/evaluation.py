"""Evaluate a GfM or depth-only model on clips with ground truth (the paper's protocol).

Two ways from a network to gamma and depth (:class:`GammaPath`):

- ``direct`` (GfM): the predicted gamma map is resized (bilinear) to the ground-truth
  resolution; depth follows in closed form at that resolution,
  ``d = h_c / (gamma - n . r)`` (:func:`models.geometry.depth_from_gamma`), with the
  predicted normal, the clip's camera height and the intrinsics scaled to the GT size.
- ``ransac`` (depth-only baselines, or a GfM's own depth as an ablation): the predicted
  depth is resized to the GT resolution (bilinear on inverse depth) and turned into gamma
  by the RANSAC road-plane fit of :mod:`adaptation.ransac`.

Ground truth: synthetic clips carry exact depth and gamma. Clips with depth only (KITTI
LiDAR) get their gamma from a RANSAC plane fit on the ground-truth points.

Predictions are always brought to the ground-truth resolution, never the other way round,
so sparse LiDAR ground truth is used as is. Metrics are computed per frame and averaged
over frames (Monodepth2); every range bin is cumulative (GT depth ``<= 20, 40, 60, 80`` m)
and the ``80`` m bin is the overall result.

Example:
    >>> cfg = EvalConfig()
    >>> cfg.bins, cfg.ransac.iterations
    ((20.0, 40.0, 60.0, 80.0), 10000)
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from adaptation.clips import Clip, load_resized, scale_intrinsics
from adaptation.triplets import reference_normal
from adaptation.metrics import (
    DEPTH_CAP,
    RANGE_BINS,
    DepthMetrics,
    GammaMetrics,
    eigen_crop_mask,
    evaluation_mask,
    mean_metrics,
    metrics_by_range,
)
from adaptation.ransac import RANSAC_ITERATIONS, RANSAC_THRESHOLD, UP, PlaneFit, gamma_from_depth_ransac
from models.checks import GeometryInputError
from models.checkpoint import load_checkpoint
from models.config import DepthNetConfig, GfMConfig
from models.depth_net import DepthNet
from models.geometry import DEFAULT_MAX_DEPTH, depth_from_gamma
from models.gfm import GfM

__all__ = [
    "BinReport",
    "EvalConfig",
    "EvaluationReport",
    "GammaPath",
    "Geometry",
    "RansacOptions",
    "evaluate_checkpoint",
    "evaluate_model",
    "image_tensor",
    "predict_geometry",
]


class GammaPath(str, enum.Enum):
    """How a model's output becomes gamma (see the module docstring)."""

    DIRECT = "direct"
    RANSAC = "ransac"


@dataclass(frozen=True)
class RansacOptions:
    """RANSAC settings (paper: 10,000 hypotheses, 0.01 m, points within 80 m)."""

    iterations: int = RANSAC_ITERATIONS
    threshold: float = RANSAC_THRESHOLD
    max_depth: float = DEPTH_CAP
    seed: int = 0


@dataclass(frozen=True)
class Geometry:
    """Road geometry of one image at one resolution (numpy, float32 maps).

    Attributes:
        gamma: ``(H, W)`` gamma (dimensionless); NaN only on the ransac path where the
            predicted depth is unusable.
        depth: ``(H, W)`` z-depth (m), finite; where ``valid`` is False (sky, horizon) it is
            :data:`models.geometry.DEFAULT_MAX_DEPTH`.
        height: ``(H, W)`` height above the road ``gamma * depth`` (m); 0 where not valid.
        valid: ``(H, W)`` bool, pixels with a finite road-relative depth.
        normal: ``(3,)`` unit road normal (camera frame, up): predicted (direct) or fitted.
        camera_height: ``h_c`` (m) used for depth: the given one (direct) or the fitted one.
        K: ``(3, 3)`` intrinsics of these maps (px).
        plane: the RANSAC fit on the ransac path, else None.
    """

    gamma: np.ndarray
    depth: np.ndarray
    height: np.ndarray
    valid: np.ndarray
    normal: np.ndarray
    camera_height: float
    K: np.ndarray
    plane: PlaneFit | None = None


def image_tensor(image: np.ndarray) -> torch.Tensor:
    """``(H, W, 3)`` uint8 RGB -> ``(1, 3, H, W)`` float32 in ``[0, 1]``."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise GeometryInputError(f"image: expected (H, W, 3) uint8 RGB, got {image.dtype} {image.shape}")
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div(255.0)[None]


def _resize(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    if tuple(x.shape[-2:]) == size:
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()[0, 0]


@torch.no_grad()
def predict_geometry(
    model: torch.nn.Module,
    image: torch.Tensor,
    K: np.ndarray,
    camera_height: float,
    *,
    out_size: tuple[int, int] | None = None,
    path: GammaPath = GammaPath.DIRECT,
    ransac: RansacOptions = RansacOptions(),
    up: np.ndarray | Sequence[float] = UP,
) -> Geometry:
    """Run a GfM or DepthNet on one image and derive gamma, depth, height and the normal.

    Args:
        model: a :class:`~models.gfm.GfM` or :class:`~models.depth_net.DepthNet` (put in eval mode).
        image: ``(1, 3, h, w)`` float RGB in ``[0, 1]`` at the model's input size.
        K: ``(3, 3)`` intrinsics of ``image`` (px).
        camera_height: ``h_c`` (m), > 0 (used on the direct path).
        out_size: ``(H, W)`` of the outputs; default the input size. Intrinsics are scaled
            to it (pixel-centre convention of :func:`adaptation.clips.scale_intrinsics`).
        path: :class:`GammaPath`; a DepthNet only supports ``ransac``.
        ransac: RANSAC settings of the ransac path.
        up: reference "up" the fitted normal is oriented to (ransac path).

    Return:
        :class:`Geometry` at ``out_size``.
    """
    if not camera_height > 0:
        raise GeometryInputError(f"camera_height: must be > 0, got {camera_height}")
    h, w = image.shape[-2:]
    size = (h, w) if out_size is None else (int(out_size[0]), int(out_size[1]))
    K_out = scale_intrinsics(np.asarray(K, dtype=np.float64), (w, h), (size[1], size[0]))
    K_t = torch.from_numpy(K_out).float()[None]
    model.eval()
    if isinstance(model, GfM):
        out = model(image)
        gamma = _resize(out.gamma[0], size)
        normal = out.normal
        if path is GammaPath.DIRECT:
            res = depth_from_gamma(gamma, K_t, normal, torch.tensor([float(camera_height)]))
            valid = _np(res.valid).astype(bool)
            g, d = _np(gamma), _np(res.depth)
            return Geometry(
                gamma=g, depth=d, height=np.where(valid, g * d, 0.0).astype(np.float32), valid=valid,
                normal=normal[0].numpy().astype(np.float64), camera_height=float(camera_height), K=K_out,
            )
        res = depth_from_gamma(gamma, K_t, normal, torch.tensor([float(camera_height)]))
        depth = np.where(_np(res.valid), _np(res.depth), np.nan)
    elif isinstance(model, DepthNet):
        if path is not GammaPath.RANSAC:
            raise GeometryInputError("path: a depth-only model has no gamma output; use GammaPath.RANSAC")
        disparity = _resize(1.0 / model(image).depth[0], size)  # resize inverse depth
        depth = _np(1.0 / disparity)
    else:
        raise GeometryInputError(f"model: expected GfM or DepthNet, got {type(model).__name__}")
    return _ransac_geometry(depth.astype(np.float64), K_out, ransac, up)


def _ransac_geometry(depth: np.ndarray, K: np.ndarray, opts: RansacOptions, up: np.ndarray | Sequence[float]) -> Geometry:
    """Gamma of a predicted ``(H, W)`` depth map (NaN = unknown) through the RANSAC plane."""
    fit = gamma_from_depth_ransac(
        depth, K, max_depth=opts.max_depth, iterations=opts.iterations, threshold=opts.threshold, seed=opts.seed, up=up
    )
    return Geometry(
        gamma=fit.gamma.astype(np.float32),
        depth=np.where(fit.valid, depth, DEFAULT_MAX_DEPTH).astype(np.float32),
        height=np.where(fit.valid, fit.gamma * depth, 0.0).astype(np.float32),
        valid=fit.valid,
        normal=fit.plane.normal,
        camera_height=fit.plane.camera_height,
        K=K,
        plane=fit.plane,
    )


@dataclass(frozen=True)
class EvalConfig:
    """Options of an evaluation run.

    Attributes:
        bins: cumulative ground-truth depth bins (m); the last one is the overall result.
        gamma_path: how predictions become gamma; None picks ``direct`` for GfM and
            ``ransac`` for depth-only models.
        eigen_crop: restrict to the Garg/Eigen crop (KITTI protocol).
        max_frames: evaluate at most this many frames per clip (evenly spaced); None: all.
        ransac: RANSAC settings (prediction path and depth-only ground truth).
    """

    bins: tuple[float, ...] = RANGE_BINS
    gamma_path: GammaPath | None = None
    eigen_crop: bool = False
    max_frames: int | None = None
    ransac: RansacOptions = field(default_factory=RansacOptions)

    def __post_init__(self) -> None:
        if not self.bins or any(b <= 0 for b in self.bins) or list(self.bins) != sorted(self.bins):
            raise GeometryInputError(f"bins: expected increasing positive edges, got {self.bins}")
        if self.max_frames is not None and self.max_frames < 1:
            raise GeometryInputError(f"max_frames: must be >= 1, got {self.max_frames}")


@dataclass(frozen=True)
class BinReport:
    """Frame-averaged metrics of one cumulative range bin.

    Attributes:
        max_depth: bin edge (m): pixels with ground-truth depth ``<= max_depth``.
        depth: metric depth (the headline, no scaling).
        depth_median_scaled: the same after per-frame median scaling (labelled as such).
        gamma: gamma metrics.
    """

    max_depth: float
    depth: DepthMetrics
    depth_median_scaled: DepthMetrics
    gamma: GammaMetrics

    def to_dict(self) -> dict[str, object]:
        return {
            "max_depth": self.max_depth,
            "depth": self.depth.to_dict(),
            "depth_median_scaled": self.depth_median_scaled.to_dict(),
            "gamma": self.gamma.to_dict(),
        }


@dataclass(frozen=True)
class EvaluationReport:
    """Result of evaluating one model on a set of clips.

    Attributes:
        model: what was evaluated (checkpoint path or a description).
        architecture: ``"gfm"`` or ``"depth"``.
        gamma_path: ``"direct"`` or ``"ransac"``.
        clips: the clip directories.
        frames: number of evaluated frames.
        gt_gamma: ``"exact"`` (synthetic), ``"ransac"`` (depth-only GT) or ``"mixed"``.
        bins: one :class:`BinReport` per bin edge, increasing.
        normal_error_deg: mean angle between the predicted (or fitted) road normal and the
            ground-truth one (exact, or the normal of the RANSAC plane of depth-only ground
            truth, e.g. LiDAR), over frames with one; None if none has.
        resolution: how predictions and ground truth were brought to one size.
        seconds: wall time of the run.
        frame_normal_errors_deg: that angle per frame (same frames, in order).
    """

    model: str
    architecture: str
    gamma_path: str
    clips: tuple[str, ...]
    frames: int
    gt_gamma: str
    bins: tuple[BinReport, ...]
    normal_error_deg: float | None
    resolution: str
    seconds: float
    frame_normal_errors_deg: tuple[float, ...] = ()

    @property
    def overall(self) -> BinReport:
        """The widest bin (``<= 80`` m by default)."""
        return self.bins[-1]

    def to_dict(self) -> dict[str, object]:
        return {
            "model": self.model,
            "architecture": self.architecture,
            "gamma_path": self.gamma_path,
            "clips": list(self.clips),
            "frames": self.frames,
            "gt_gamma": self.gt_gamma,
            "normal_error_deg": self.normal_error_deg,
            "resolution": self.resolution,
            "seconds": self.seconds,
            "bins": [b.to_dict() for b in self.bins],
        }

    def format_table(self) -> str:
        """The metrics per range bin as fixed-width text tables."""

        def fmt(v: float) -> str:
            return "     nan" if v != v else f"{v:8.4f}"

        lines = [
            f"model: {self.model} ({self.architecture}, gamma path: {self.gamma_path})",
            f"frames: {self.frames} from {len(self.clips)} clip(s); GT gamma: {self.gt_gamma}; {self.resolution}",
        ]
        if self.normal_error_deg is not None:
            lines.append(f"road normal error: {self.normal_error_deg:.3f} deg")
        depth_cols = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
        for title, attr in (("depth (metric)", "depth"), ("depth (median-scaled)", "depth_median_scaled")):
            lines += ["", title, "   range  " + "".join(f"{c:>9}" for c in depth_cols) + "   pixels" + ("    scale" if "median" in attr else "")]
            for b in self.bins:
                m: DepthMetrics = getattr(b, attr)
                row = f"  <={b.max_depth:4.0f}m " + "".join(" " + fmt(getattr(m, c)) for c in depth_cols) + f" {m.count:8d}"
                if m.median_scale is not None:
                    row += " " + fmt(m.median_scale)
                lines.append(row)
        gamma_cols = ("abs_diff", "rmse", "rmse_log", "a1", "a2", "a3")
        lines += ["", "gamma", "   range  " + "".join(f"{c:>9}" for c in gamma_cols) + "   pixels"]
        for b in self.bins:
            lines.append(f"  <={b.max_depth:4.0f}m " + "".join(" " + fmt(getattr(b.gamma, c)) for c in gamma_cols) + f" {b.gamma.count:8d}")
        return "\n".join(lines)


@dataclass(frozen=True)
class _FrameResult:
    depth: list[DepthMetrics]
    depth_median: list[DepthMetrics]
    gamma: list[GammaMetrics]
    normal_error_deg: float | None
    exact_gamma: bool


def _frame_indices(n: int, max_frames: int | None) -> list[int]:
    if max_frames is None or max_frames >= n:
        return list(range(n))
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, max_frames)})


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _evaluate_frame(model: torch.nn.Module, clip: Clip, i: int, size: tuple[int, int], path: GammaPath, cfg: EvalConfig) -> _FrameResult | None:
    gt = clip.load_ground_truth(i)
    if gt is None:
        return None
    image, K_model = load_resized(clip, i, size[1], size[0])
    up = reference_normal(clip)
    pred = predict_geometry(
        model, image_tensor(image), K_model, clip.camera_height,
        out_size=(clip.height, clip.width), path=path, ransac=cfg.ransac, up=up,
    )
    mask = gt.valid & evaluation_mask(gt.depth, max_depth=cfg.bins[-1])
    if cfg.eigen_crop:
        mask &= eigen_crop_mask(clip.height, clip.width)
    exact = gt.gamma is not None
    gt_normal = gt.normal
    if exact:
        gt_gamma = gt.gamma
    else:
        fit = gamma_from_depth_ransac(
            gt.depth, clip.K, valid=gt.valid, max_depth=cfg.ransac.max_depth,
            iterations=cfg.ransac.iterations, threshold=cfg.ransac.threshold, seed=cfg.ransac.seed, up=up,
        )
        gt_gamma, gt_normal = fit.gamma, fit.plane.normal  # the LiDAR road plane's normal
    metric = metrics_by_range(pred.depth, gt.depth, mask, pred_gamma=pred.gamma, gt_gamma=gt_gamma, bins=cfg.bins)
    scaled = metrics_by_range(pred.depth, gt.depth, mask, bins=cfg.bins, median_scaling=True)
    return _FrameResult(
        depth=[b.depth for b in metric],
        depth_median=[b.depth for b in scaled],
        gamma=[b.gamma for b in metric],  # type: ignore[misc]
        normal_error_deg=None if gt_normal is None else _angle_deg(pred.normal, gt_normal),
        exact_gamma=exact,
    )


def evaluate_model(
    model: torch.nn.Module,
    clips: Sequence[Clip],
    cfg: EvalConfig = EvalConfig(),
    *,
    name: str = "model",
    progress: Callable[[int, int], None] | None = None,
) -> EvaluationReport:
    """Evaluate a GfM or DepthNet on every frame with ground truth of ``clips``.

    Args:
        model: :class:`~models.gfm.GfM` or :class:`~models.depth_net.DepthNet`; it runs at
            its config's input size (``model.config.height, .width``).
        clips: clips; frames without ground truth are skipped.
        cfg: evaluation options.
        name: label of the model in the report.
        progress: called as ``progress(done, total)`` after each frame.

    Return:
        :class:`EvaluationReport`.

    Raises:
        GeometryInputError: unsupported model, or no frame with ground truth.
    """
    if isinstance(model, GfM):
        arch, default_path = "gfm", GammaPath.DIRECT
    elif isinstance(model, DepthNet):
        arch, default_path = "depth", GammaPath.RANSAC
    else:
        raise GeometryInputError(f"model: expected GfM or DepthNet, got {type(model).__name__}")
    path = cfg.gamma_path or default_path
    config: GfMConfig | DepthNetConfig = model.config  # type: ignore[assignment]
    size = (config.height, config.width)
    work = [(c, i) for c in clips for i in _frame_indices(len(c), cfg.max_frames)]
    t0 = time.perf_counter()
    results: list[_FrameResult] = []
    for done, (clip, i) in enumerate(work, start=1):
        r = _evaluate_frame(model, clip, i, size, path, cfg)
        if r is not None:
            results.append(r)
        if progress is not None:
            progress(done, len(work))
    if not results:
        raise GeometryInputError("clips: no frame has ground truth to evaluate against")
    bins = tuple(
        BinReport(
            max_depth=float(edge),
            depth=mean_metrics([r.depth[k] for r in results]),
            depth_median_scaled=mean_metrics([r.depth_median[k] for r in results]),
            gamma=mean_metrics([r.gamma[k] for r in results]),
        )
        for k, edge in enumerate(cfg.bins)
    )
    normals = [r.normal_error_deg for r in results if r.normal_error_deg is not None]
    exact = {r.exact_gamma for r in results}
    return EvaluationReport(
        model=name,
        architecture=arch,
        gamma_path=path.value,
        clips=tuple(str(c.root) for c in clips),
        frames=len(results),
        gt_gamma="mixed" if len(exact) > 1 else ("exact" if exact.pop() else "ransac"),
        bins=bins,
        normal_error_deg=float(np.mean(normals)) if normals else None,
        resolution=f"predictions at {size[1]}x{size[0]} resized to the ground-truth resolution",
        seconds=time.perf_counter() - t0,
        frame_normal_errors_deg=tuple(normals),
    )


def evaluate_checkpoint(
    checkpoint: str | Path,
    clips: Sequence[Clip],
    cfg: EvalConfig = EvalConfig(),
    *,
    progress: Callable[[int, int], None] | None = None,
) -> EvaluationReport:
    """Load a checkpoint (:func:`models.checkpoint.load_checkpoint`) and :func:`evaluate_model` it."""
    loaded = load_checkpoint(checkpoint)
    return evaluate_model(loaded.model, clips, cfg, name=str(checkpoint), progress=progress)
