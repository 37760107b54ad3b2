"""Depth and gamma metrics of the paper's evaluation protocol (numpy, pure functions).

Depth metrics follow Monodepth2 (Abs Rel, Sq Rel, RMSE, RMSE log, delta < 1.25^k); gamma
metrics follow the paper's gamma section (Abs Diff, RMSE, RMSE log with an offset, and the
modified delta). Every function takes one image (or any pooled set of pixels) and returns a
frozen dataclass; :func:`mean_metrics` averages per-image results the way Monodepth2 does.

Convention:
    - Depth is z-depth in metres (``docs/METHOD.md``).
    - Evaluated pixels: ``mask & isfinite(gt) & (gt > DEPTH_MIN) & (gt <= DEPTH_CAP)``,
      i.e. ground truth beyond the 80 m cap is left out, never clipped into range.
    - Predictions are clamped to ``[DEPTH_MIN, DEPTH_CAP]`` (after median scaling, if any).
    - Range bins are cumulative: the bin ``<= 40 m`` holds every pixel whose *ground-truth*
      depth is in ``(DEPTH_MIN, 40]`` (the paper's "maximum depth range" tables).
    - Metric (unscaled) depth is the headline. Median-scaled results carry the scale
      ``median(gt) / median(pred)`` taken over the same evaluated pixels, in
      ``DepthMetrics.median_scale``; it is ``None`` for metric results.
    - Gamma RMSE log uses the signed log ``slog(g) = sign(g) * ln(1 + |g| / c)`` with
      ``c = GAMMA_LOG_OFFSET = 0.01``: continuous through zero, sign-preserving, linear
      (``g / c``) for ``|g| << c`` and logarithmic for ``|g| >> c``.
    - Gamma delta_k: a pixel is correct if ``|g_pred - g_gt| < GAMMA_ABS_TOL`` (0.01), or if
      ``g_pred`` and ``g_gt`` are both non-zero with the same sign and
      ``max(g_pred / g_gt, g_gt / g_pred) < 1.25^k``. Opposite signs (or a zero) can only
      pass through the absolute tolerance.

Example:
    >>> import numpy as np
    >>> gt = np.array([10.0, 20.0, 30.0])
    >>> m = depth_metrics(gt * 1.1, gt)
    >>> round(m.abs_rel, 6), m.count
    (0.1, 3)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from models.checks import GeometryInputError

__all__ = [
    "DEPTH_CAP",
    "DEPTH_MIN",
    "EIGEN_CROP",
    "GAMMA_ABS_TOL",
    "GAMMA_LOG_OFFSET",
    "RANGE_BINS",
    "DepthMetrics",
    "GammaMetrics",
    "RangeBinMetrics",
    "depth_metrics",
    "eigen_crop_mask",
    "evaluation_mask",
    "gamma_metrics",
    "mean_metrics",
    "metrics_by_range",
    "signed_log_offset",
]

DEPTH_CAP = 80.0
"""Maximum evaluated ground-truth depth and upper clamp for predictions (m)."""
DEPTH_MIN = 1e-3
"""Minimum evaluated ground-truth depth and lower clamp for predictions (m)."""
RANGE_BINS: tuple[float, ...] = (20.0, 40.0, 60.0, 80.0)
"""Upper edges (m, inclusive) of the cumulative ground-truth depth bins."""
GAMMA_ABS_TOL = 0.01
"""Absolute gamma tolerance of the modified delta accuracy."""
GAMMA_LOG_OFFSET = 0.01
"""Offset ``c`` of the signed log ``sign(g) ln(1 + |g| / c)`` used by gamma RMSE log."""
EIGEN_CROP: tuple[float, float, float, float] = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
"""Garg/Eigen KITTI crop as fractions ``(top, bottom)`` of H and ``(left, right)`` of W."""


def _float_field_dict(obj: object) -> dict[str, float | int | None]:
    """``dataclasses.asdict`` with NaN turned into ``None`` (valid JSON)."""
    out: dict[str, float | int | None] = {}
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        out[f.name] = None if isinstance(v, float) and math.isnan(v) else v
    return out


@dataclass(frozen=True)
class DepthMetrics:
    """Depth errors over one set of pixels.

    Attributes:
        abs_rel: mean ``|p - g| / g``.
        sq_rel: mean ``(p - g)^2 / g`` (m).
        rmse: ``sqrt(mean((p - g)^2))`` (m).
        rmse_log: ``sqrt(mean((ln p - ln g)^2))``.
        a1, a2, a3: fraction with ``max(p / g, g / p) < 1.25, 1.25^2, 1.25^3``.
        count: number of evaluated pixels (0 means every other field is NaN).
        median_scale: ``median(g) / median(p)`` if median scaling was applied, else None.
    """

    abs_rel: float
    sq_rel: float
    rmse: float
    rmse_log: float
    a1: float
    a2: float
    a3: float
    count: int
    median_scale: float | None = None

    def to_dict(self) -> dict[str, float | int | None]:
        """Plain dict for JSON (NaN becomes None)."""
        return _float_field_dict(self)


@dataclass(frozen=True)
class GammaMetrics:
    """Gamma errors over one set of pixels (see the module Convention for the definitions).

    Attributes:
        abs_diff: mean ``|gp - gg|``.
        rmse: ``sqrt(mean((gp - gg)^2))``.
        rmse_log: ``sqrt(mean((slog(gp) - slog(gg))^2))`` with offset ``GAMMA_LOG_OFFSET``.
        a1, a2, a3: modified delta accuracies (tolerance 0.01, ratio 1.25^k, same sign).
        count: number of evaluated pixels (0 means every other field is NaN).
    """

    abs_diff: float
    rmse: float
    rmse_log: float
    a1: float
    a2: float
    a3: float
    count: int

    def to_dict(self) -> dict[str, float | int | None]:
        """Plain dict for JSON (NaN becomes None)."""
        return _float_field_dict(self)


@dataclass(frozen=True)
class RangeBinMetrics:
    """Metrics of the pixels whose ground-truth depth is ``<= max_depth`` (m)."""

    max_depth: float
    depth: DepthMetrics
    gamma: GammaMetrics | None = None

    def to_dict(self) -> dict[str, object]:
        """Plain dict for JSON."""
        return {
            "max_depth": self.max_depth,
            "depth": self.depth.to_dict(),
            "gamma": None if self.gamma is None else self.gamma.to_dict(),
        }


def _as_pair(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, ...]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise GeometryInputError(f"pred: expected the shape of gt {gt.shape}, got {pred.shape}")
    if mask is None:
        mask = np.ones(gt.shape, dtype=bool)
    else:
        mask = np.asarray(mask)
        if mask.shape != gt.shape:
            raise GeometryInputError(f"mask: expected the shape of gt {gt.shape}, got {mask.shape}")
        mask = mask.astype(bool)
    return pred, gt, mask


def evaluation_mask(
    gt_depth: np.ndarray,
    mask: np.ndarray | None = None,
    max_depth: float = DEPTH_CAP,
    min_depth: float = DEPTH_MIN,
) -> np.ndarray:
    """Pixels that enter the depth metrics.

    Args:
        gt_depth: ground-truth z-depth (m), any shape ``S``; non-finite or 0 means no GT.
        mask: optional extra mask of shape ``S`` (e.g. :func:`eigen_crop_mask`).
        max_depth: upper edge (inclusive) on ground-truth depth (m).
        min_depth: lower edge (exclusive) on ground-truth depth (m).

    Return:
        Boolean array of shape ``S``.
    """
    gt = np.asarray(gt_depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gt) & (gt > min_depth) & (gt <= max_depth)
    if mask is not None:
        if np.shape(mask) != gt.shape:
            raise GeometryInputError(f"mask: expected the shape of gt {gt.shape}, got {np.shape(mask)}")
        valid &= np.asarray(mask, dtype=bool)
    return valid


def _nan_depth(median_scaling: bool) -> DepthMetrics:
    nan = float("nan")
    return DepthMetrics(nan, nan, nan, nan, nan, nan, nan, 0, nan if median_scaling else None)


def depth_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    max_depth: float = DEPTH_CAP,
    min_depth: float = DEPTH_MIN,
    median_scaling: bool = False,
) -> DepthMetrics:
    """Monodepth2 depth metrics over the evaluated pixels.

    Args:
        pred: predicted z-depth (m), any shape ``S``.
        gt: ground-truth z-depth (m), shape ``S``; pixels outside ``(min_depth, max_depth]``
            or non-finite are left out.
        mask: optional boolean mask of shape ``S`` restricting the evaluated pixels.
        max_depth: ground-truth cap and prediction upper clamp (m).
        min_depth: ground-truth floor and prediction lower clamp (m).
        median_scaling: multiply ``pred`` by ``median(gt) / median(pred)`` over the evaluated
            pixels before clamping (the scale is returned in ``median_scale``).

    Return:
        :class:`DepthMetrics`; all NaN with ``count = 0`` if no pixel is evaluated.

    Example:
        >>> import numpy as np
        >>> m = depth_metrics(np.array([2.0, 4.0]), np.array([1.0, 4.0]))
        >>> m.abs_rel, m.a1
        (0.5, 0.5)
    """
    pred, gt, mask = _as_pair(pred, gt, mask)
    valid = evaluation_mask(gt, mask, max_depth, min_depth) & ~np.isnan(pred)
    if not valid.any():
        return _nan_depth(median_scaling)
    p, g = pred[valid], gt[valid]
    scale: float | None = None
    if median_scaling:
        scale = float(np.median(g) / max(np.median(p), min_depth))
        p = p * scale
    p = np.clip(p, min_depth, max_depth)
    thresh = np.maximum(g / p, p / g)
    return DepthMetrics(
        abs_rel=float(np.mean(np.abs(p - g) / g)),
        sq_rel=float(np.mean((p - g) ** 2 / g)),
        rmse=float(np.sqrt(np.mean((p - g) ** 2))),
        rmse_log=float(np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2))),
        a1=float(np.mean(thresh < 1.25)),
        a2=float(np.mean(thresh < 1.25**2)),
        a3=float(np.mean(thresh < 1.25**3)),
        count=int(valid.sum()),
        median_scale=scale,
    )


def signed_log_offset(g: np.ndarray, offset: float = GAMMA_LOG_OFFSET) -> np.ndarray:
    """Signed log used by gamma RMSE log: ``sign(g) * ln(1 + |g| / offset)``.

    Args:
        g: gamma values, any shape.
        offset: ``c > 0``; below ``|g| ~ c`` the map is about linear, ``g / c``.

    Return:
        Array of the shape of ``g``.
    """
    g = np.asarray(g, dtype=np.float64)
    return np.sign(g) * np.log1p(np.abs(g) / offset)


def gamma_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    abs_tol: float = GAMMA_ABS_TOL,
    log_offset: float = GAMMA_LOG_OFFSET,
) -> GammaMetrics:
    """Gamma metrics of the paper (Abs Diff, RMSE, RMSE log, modified delta).

    Args:
        pred: predicted gamma (dimensionless), any shape ``S``.
        gt: ground-truth gamma, shape ``S``; non-finite pixels are left out.
        mask: optional boolean mask of shape ``S``.
        abs_tol: absolute tolerance that counts a pixel correct in every delta_k.
        log_offset: offset ``c`` of :func:`signed_log_offset`.

    Return:
        :class:`GammaMetrics`; all NaN with ``count = 0`` if no pixel is evaluated.

    Example:
        >>> import numpy as np
        >>> m = gamma_metrics(np.array([0.005, -0.1]), np.array([0.0, 0.1]))
        >>> m.a1  # first pixel passes the 0.01 tolerance, second has the wrong sign
        0.5
    """
    pred, gt, mask = _as_pair(pred, gt, mask)
    valid = mask & np.isfinite(gt) & np.isfinite(pred)
    if not valid.any():
        nan = float("nan")
        return GammaMetrics(nan, nan, nan, nan, nan, nan, 0)
    p, g = pred[valid], gt[valid]
    diff = np.abs(p - g)
    close = diff < abs_tol
    same_sign = (np.sign(p) == np.sign(g)) & (p != 0) & (g != 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(same_sign, np.maximum(p / g, g / p), np.inf)
    return GammaMetrics(
        abs_diff=float(np.mean(diff)),
        rmse=float(np.sqrt(np.mean(diff**2))),
        rmse_log=float(np.sqrt(np.mean((signed_log_offset(p, log_offset) - signed_log_offset(g, log_offset)) ** 2))),
        a1=float(np.mean(close | (ratio < 1.25))),
        a2=float(np.mean(close | (ratio < 1.25**2))),
        a3=float(np.mean(close | (ratio < 1.25**3))),
        count=int(valid.sum()),
    )


def metrics_by_range(
    pred_depth: np.ndarray,
    gt_depth: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    pred_gamma: np.ndarray | None = None,
    gt_gamma: np.ndarray | None = None,
    bins: Sequence[float] = RANGE_BINS,
    median_scaling: bool = False,
) -> list[RangeBinMetrics]:
    """Depth (and optionally gamma) metrics for each cumulative ground-truth depth bin.

    Args:
        pred_depth: predicted z-depth (m), shape ``S``.
        gt_depth: ground-truth z-depth (m), shape ``S``; also decides the bin of each pixel.
        mask: optional boolean mask of shape ``S``.
        pred_gamma: predicted gamma, shape ``S`` (with ``gt_gamma``) to add gamma metrics.
        gt_gamma: ground-truth gamma, shape ``S``.
        bins: inclusive upper edges (m); each bin is ``(DEPTH_MIN, edge]``.
        median_scaling: see :func:`depth_metrics` (the scale is computed per bin).

    Return:
        One :class:`RangeBinMetrics` per edge, in the order of ``bins``.
    """
    if (pred_gamma is None) != (gt_gamma is None):
        raise GeometryInputError("pred_gamma/gt_gamma: give both or neither")
    out = []
    for edge in bins:
        in_bin = evaluation_mask(gt_depth, mask, max_depth=float(edge))
        depth = depth_metrics(pred_depth, gt_depth, in_bin, max_depth=float(edge), median_scaling=median_scaling)
        gamma = None if pred_gamma is None else gamma_metrics(pred_gamma, gt_gamma, in_bin)  # type: ignore[arg-type]
        out.append(RangeBinMetrics(max_depth=float(edge), depth=depth, gamma=gamma))
    return out


M = TypeVar("M", DepthMetrics, GammaMetrics)


def mean_metrics(items: Sequence[M]) -> M:
    """Average per-image metrics (Monodepth2 style: every image weighs the same).

    Items with ``count == 0`` are skipped; ``count`` of the result is the total pixel count
    and ``median_scale`` (depth) the mean of the per-image scales.

    Args:
        items: a non-empty sequence of :class:`DepthMetrics` or of :class:`GammaMetrics`.

    Return:
        One metrics object of the same type (all NaN, count 0, if every item is empty).
    """
    if not items:
        raise GeometryInputError("items: expected at least one metrics object")
    cls = type(items[0])
    if any(type(i) is not cls for i in items):
        raise GeometryInputError("items: mixes metric types")
    used = [i for i in items if i.count > 0]
    values: dict[str, object] = {}
    for f in dataclasses.fields(cls):
        if f.name == "count":
            values[f.name] = int(sum(i.count for i in used))
        elif f.name == "median_scale":
            scales = [i.median_scale for i in used if i.median_scale is not None]  # type: ignore[union-attr]
            had = any(i.median_scale is not None for i in items)  # type: ignore[union-attr]
            values[f.name] = (float(np.mean(scales)) if scales else float("nan")) if had else None
        else:
            values[f.name] = float(np.mean([getattr(i, f.name) for i in used])) if used else float("nan")
    return cls(**values)  # type: ignore[arg-type]


def eigen_crop_mask(height: int, width: int) -> np.ndarray:
    """Garg/Eigen crop for KITTI evaluation as a boolean mask.

    Args:
        height: image height H (px) of the ground truth.
        width: image width W (px).

    Return:
        ``(H, W)`` bool, True inside rows ``[int(0.4081 H), int(0.9919 H))`` and columns
        ``[int(0.0359 W), int(0.9641 W))`` (Monodepth2's integer truncation).

    Example:
        >>> int(eigen_crop_mask(375, 1242).sum())
        251354
    """
    if height <= 0 or width <= 0:
        raise GeometryInputError(f"height/width: must be > 0, got {height}x{width}")
    top, bottom, left, right = EIGEN_CROP
    crop = np.array([top * height, bottom * height, left * width, right * width]).astype(np.int32)
    mask = np.zeros((height, width), dtype=bool)
    mask[crop[0] : crop[1], crop[2] : crop[3]] = True
    return mask
