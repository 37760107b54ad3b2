"""Evaluate a GfM or depth-only model on clips with ground truth (the paper's protocol).

Predictions come from the library's one pipeline, :func:`models.predict.predict`, at the
ground-truth resolution: ``direct`` gamma and closed-form depth for a GfM, ``ransac`` gamma
from the predicted depth for depth-only baselines (:class:`models.predict.GammaPath`).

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

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adaptation.data.clips import Clip
from adaptation.evaluation.metrics import (
    RANGE_BINS,
    DepthMetrics,
    GammaMetrics,
    eigen_crop_mask,
    evaluation_mask,
    mean_metrics,
    metrics_by_range,
)
from adaptation.triplets import reference_normal
from models.camera import PinholeCamera
from models.checks import GeometryInputError
from models.checkpoint import load_checkpoint
from models.config import DepthNetConfig, GfMConfig, input_size
from models.depth_net import DepthNet
from models.geometry import DEFAULT_MAX_DEPTH
from models.gfm import GfM
from models.predict import GammaPath, RansacOptions, for_inference, predict
from models.ransac import gamma_from_depth_ransac

__all__ = [
    "BinReport",
    "EvalConfig",
    "EvaluationReport",
    "evaluate_checkpoint",
    "evaluate_model",
]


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


def _evaluate_frame(model: GfM | DepthNet, clip: Clip, i: int, path: GammaPath, cfg: EvalConfig) -> _FrameResult | None:
    gt = clip.load_ground_truth(i)
    if gt is None:
        return None
    up = reference_normal(clip)
    camera = PinholeCamera(clip.K, clip.width, clip.height, clip.camera_height)
    pred = predict(model, clip.load_image(i), camera, output_size=camera.size, gamma_path=path, ransac=cfg.ransac, up=up)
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
    # a pixel the model leaves without depth (sky, horizon) is scored as "far", as the
    # metrics' cap scores any depth beyond it
    depth = np.where(pred.valid, pred.depth, DEFAULT_MAX_DEPTH)
    metric = metrics_by_range(depth, gt.depth, mask, pred_gamma=pred.gamma, gt_gamma=gt_gamma, bins=cfg.bins)
    scaled = metrics_by_range(depth, gt.depth, mask, bins=cfg.bins, median_scaling=True)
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
    width, height = input_size(config)
    size = (height, width)
    work = [(c, i) for c in clips for i in _frame_indices(len(c), cfg.max_frames)]
    t0 = time.perf_counter()
    results: list[_FrameResult] = []
    for done, (clip, i) in enumerate(work, start=1):
        r = _evaluate_frame(model, clip, i, path, cfg)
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
    return evaluate_model(for_inference(loaded.model), clips, cfg, name=str(checkpoint), progress=progress)
