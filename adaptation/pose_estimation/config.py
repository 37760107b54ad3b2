"""What pose estimation is told (:class:`PoseEstimationConfig`) and what it answers
(:class:`PairEstimate` per frame pair, :class:`EstimatedPoses` per clip)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from models.road_region import LANE_ROAD_REGION, PAPER_ROAD_REGION, RoadRegion

__all__ = ["EstimatedPoses", "PairEstimate", "PoseEstimationConfig", "failed_pair"]


@dataclass(frozen=True)
class PoseEstimationConfig:
    """Thresholds and knobs of the two-view pose estimator (px are at native resolution).

    Attributes:
        max_corners: Shi-Tomasi corners on the whole frame.
        corner_quality: their quality level (fraction of the best corner response).
        road_max_corners: extra corners inside the road trapezoid.
        road_corner_quality: their (lower) quality level.
        min_corner_distance_px: minimum distance between corners (px).
        lk_window_px: Lucas-Kanade window side (px, odd).
        lk_levels: pyramid levels above the base image.
        fb_max_error_px: forward-backward tracking error a track may have (px).
        ransac_threshold_px: essential-matrix RANSAC threshold (px, Sampson distance).
        ransac_confidence: RANSAC confidence.
        essential_estimator: ``"usac_accurate"`` (OpenCV's USAC with local optimisation and a
            final least-squares fit on the inliers, GC-RANSAC) or ``"ransac"`` (the plain
            five-point RANSAC: the best minimal sample, never refined). On KITTI 04's 50 pairs
            USAC cuts the median translation-direction error from 0.79 to 0.28 degrees and the
            mean speed ratio from 0.974 to 0.989 (``benchmarks/pose_scale_sources.py``).
        min_tracks: fewer surviving tracks -> ``"textureless"`` / ``"few_tracks"``.
        min_parallax_px: median track length below this -> ``"static"`` (checked before the
            essential matrix, which is undefined without translation).
        min_translation_parallax_px: median rotation-compensated flow of the inliers
            (``|p_{k+1} - K R K^-1 p_k|``) below this -> ``"low_parallax"`` (pure rotation).
        min_inliers: essential-matrix inliers (after cheirality) below this -> ``"few_inliers"``.
        min_inlier_ratio: inliers / tracks below this -> ``"low_inlier_ratio"``.
        road_region: where road corners are added
            (:data:`models.road_region.PAPER_ROAD_REGION`), and where the road plane is fitted
            when ``plane_region`` gives none.
        plane_region: where the road plane is fitted first
            (:data:`models.road_region.LANE_ROAD_REGION`, the middle of the trapezoid: its
            verges pull the scale). Set it to ``road_region`` for the wide trapezoid alone.
        max_road_depth: road points farther than this many camera heights are not used
            (their triangulated depth is too noisy).
        min_road_points: plane inliers below this -> ``"few_road_points"``.
        plane_threshold: plane RANSAC inlier distance as a fraction of the camera height
            (0.03 is 5 cm at 1.65 m; unit free, since the triangulation has ``|t| = 1``).
        plane_iterations: plane RANSAC hypotheses.
        max_normal_angle_deg: road normal vs mounting normal; hypotheses beyond it are
            discarded and a final normal beyond it -> ``"road_normal"``. 5 degrees, the gate's
            normal limit (``GateConfig.max_normal_deg``): on KITTI 04 with the mounting pitch
            stated 4 degrees wrong it keeps 50 of 50 pairs against 15 at 3 degrees, with the same
            errors as with the pitch right (``benchmarks/pose_normal_limit.py``; with the pitch
            right both limits keep 50, where the plain RANSAC of ``essential_estimator`` kept 46
            at 3 degrees).
        dense_refine: refine the plane ``m = n / h`` by dense photometric alignment of the
            road (``plane_region``, then ``road_region``) through the plane homography (coarse
            to fine, Gauss-Newton, Tukey, with a gain/bias brightness model; twice with
            ``dense_static_mask``). Uses every textured road pixel instead of the
            ~100 tracked corners; on KITTI 04 with its GT poses it cuts the spread of the
            fitted camera height from ~8 % to ~2 %.
        dense_levels: pyramid levels of the dense alignment.
        dense_iterations: Gauss-Newton iterations per level.
        dense_max_width: the finest level used is the first whose width is <= this (px);
            finer levels cost time and, measured on KITTI, add no accuracy.
        consistent_tilt_deg: free dense fits beyond the normal limit that agree to within this
            (median angle to their mean, at least 3 of them) see a real tilt, and their pairs
            are dropped instead of scaled by the mounting normal's plane.
        speed_window, max_speed_deviation: a pair whose metric step per recorded frame is
            more than ``max_speed_deviation`` (relative) from the straight line in log speed
            that most of the ok pairs within ``speed_window`` pairs of it agree on (at least 5)
            is dropped as ``"inconsistent_speed"``. 0.2 is about 4 sd of KITTI 04's per-pair scale
            noise (4.9 %) and under half the smallest lock-on error seen (44 %).
        smooth_speeds: replace each ok pair's metric step by the robust straight line in log
            speed that the ok pairs within ``speed_window`` pairs of it fit (Huber, then Tukey
            IRLS), after the drop above: a sliding-window refinement of the per-pair road scale.
            On KITTI 04 it cuts the per-pair speed-ratio sd from 0.049 to 0.024 (scale error p90
            0.076 -> 0.039) and moved the mean from 0.989 to 0.992 with the plane fitted in the
            whole trapezoid (``benchmarks/pose_benchmark.py``, ``benchmarks/pose_scale_sources.py``);
            with the lane's plane (``plane_region``) the mean is 0.993 without it and 0.991 with
            it. Off by default: adapting on KITTI 04 with it (whole-trapezoid plane, 3 seeds, 100
            steps) ends at depth Abs Rel 0.147 +- 0.001 and a road normal 0.73 deg off, against
            0.141 +- 0.003 and 0.54 deg without; gamma 0.0149 against 0.0150, and the held-out
            synthetic rigs unchanged. Better scales, worse adapted depth: not understood
            (``docs/BENCHMARKS_FINDINGS.md``).
        dense_tukey: Tukey (redescending) instead of Huber weights in the dense alignment. On
            KITTI 04 (measured with the plain RANSAC essential matrix) Tukey keeps 50 of 50
            pairs (scale error median 0.041, p90 0.130), Huber 44 (0.035, 0.101): Huber's pairs
            are a little better, Tukey's six more pass.
        dense_static_mask: fit the dense plane a second time without the road pixels that the
            unwarped frame b explains at least as well as the first plane does, in 5 x 5 windows
            (Monodepth2's auto-mask, for the plane: a lead vehicle that holds its distance keeps
            its place in the image). Scale error median / p90 without -> with it
            (``benchmarks/pose_plane_region.py``): the synthetic queue 0.045 / 0.082 -> 0.022 /
            0.063, urban-traffic 0.063 / 0.152 -> 0.040 / 0.145, KITTI 04 0.027 / 0.053 -> 0.025
            / 0.058 (mean 0.9929 -> 0.9927); worse in the tail on kitti-like (p90 0.121 -> 0.130)
            and low-pitched-bumpy (0.026 -> 0.042). A per-pixel comparison, without the windows,
            dropped two more kitti-like pairs and moved its mean 0.991 -> 0.977.
        dense_min_gradient: road pixels whose gradient magnitude (8-bit levels per px) is
            below this carry no information and are skipped.
        max_speed: plausible translation per frame (m); above -> ``"implausible_speed"``.
        max_rotation_deg: plausible rotation per frame (deg); above -> ``"implausible_rotation"``.
        min_image_side: frames with a smaller side (px) -> ``"image_too_small"``.
        seed: seed of the plane RANSAC (OpenCV's RANSAC is seeded through ``cv2.setRNGSeed``).
    """

    max_corners: int = 2000
    corner_quality: float = 0.01
    road_max_corners: int = 1500
    road_corner_quality: float = 0.001
    min_corner_distance_px: float = 7.0
    lk_window_px: int = 21
    lk_levels: int = 3
    fb_max_error_px: float = 0.5
    ransac_threshold_px: float = 1.0
    ransac_confidence: float = 0.999
    essential_estimator: Literal["usac_accurate", "ransac"] = "usac_accurate"
    min_tracks: int = 40
    min_parallax_px: float = 1.0
    min_translation_parallax_px: float = 0.5
    min_inliers: int = 30
    min_inlier_ratio: float = 0.3
    road_region: RoadRegion = PAPER_ROAD_REGION
    plane_region: RoadRegion = LANE_ROAD_REGION
    max_road_depth: float = 25.0
    min_road_points: int = 15
    plane_threshold: float = 0.03
    plane_iterations: int = 2000
    max_normal_angle_deg: float = 5.0
    dense_refine: bool = True
    dense_levels: int = 3
    dense_iterations: int = 8
    dense_max_width: int = 640
    dense_min_gradient: float = 0.5
    dense_tukey: bool = True
    dense_static_mask: bool = True
    consistent_tilt_deg: float = 1.5
    speed_window: int = 10
    smooth_speeds: bool = False
    max_speed_deviation: float = 0.2
    max_speed: float = 6.0
    max_rotation_deg: float = 10.0
    min_image_side: int = 32
    seed: int = 0


@dataclass(frozen=True)
class PairEstimate:
    """Relative pose of frames ``(k, k+1)`` with its quality numbers.

    Attributes:
        T: ``(4, 4)`` float64, frame k -> frame k+1 rigid transform, ``P_{k+1} = R P_k + t``,
            t in metres. When ``ok`` is False it is the best partial estimate (identity where
            nothing could be estimated, zero translation where the scale is unknown) and is
            not a metric pose.
        ok: passed the quality test.
        reason: why not, when not ok (``"static"``, ``"textureless"``, ``"few_road_points"``, ...).
        inliers: essential-matrix inliers (after the cheirality check).
        inlier_ratio: inliers / forward-backward consistent tracks.
        parallax_px: median flow magnitude of the inliers (px, native resolution); before the
            essential matrix (static pairs) the median over all tracks.
        road_points: road points the plane was fitted to (plane inliers).
        road_normal: ``(3,)`` unit up normal of the road plane in frame k's camera (NaN if none).
        normal_angle_deg: angle between the fitted road plane and the mounting normal (deg; NaN
            if none): ``road_normal``'s, or with ``plane_model`` ``"mounting"`` the free fit's
            that was set aside for being beyond the limit.
        scale: metres per unit of the essential-matrix translation (= |t| in m; NaN if none).
        plane_model: the road plane the scale came from: ``"free"`` or ``"mounting"`` (dense
            alignment, a free tilt or the mounting normal's), ``"sparse"`` (tracks alone), or
            None when no plane was fitted.
        fitted_normal: ``(3,)`` the fitted (free or sparse) plane's unit normal, NaN if none;
            equal to ``road_normal`` unless the mounting normal's plane replaced it.
    """

    T: np.ndarray
    ok: bool
    reason: str | None
    inliers: int
    inlier_ratio: float
    parallax_px: float
    road_points: int
    road_normal: np.ndarray
    normal_angle_deg: float
    scale: float
    plane_model: str | None = None
    fitted_normal: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))

    def as_dict(self) -> dict:
        """JSON-friendly dict (NaN becomes None)."""

        def f(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {
            "T": self.T.tolist(),
            "ok": bool(self.ok),
            "reason": self.reason,
            "inliers": int(self.inliers),
            "inlier_ratio": f(self.inlier_ratio),
            "parallax_px": f(self.parallax_px),
            "road_points": int(self.road_points),
            "road_normal": None if not np.isfinite(self.road_normal).all() else [float(x) for x in self.road_normal],
            "normal_angle_deg": f(self.normal_angle_deg),
            "scale": f(self.scale),
            "plane_model": self.plane_model,
        }


@dataclass(frozen=True)
class EstimatedPoses:
    """Poses of a clip estimated pair by pair.

    Attributes:
        poses: ``(N, 4, 4)`` camera-to-world, frame 0 = world, chained from the pairs; a failed
            pair is bridged with the motion of the nearest ok pair (previous, else next;
            identity if none) and flagged in ``pair_ok``.
        pairs: ``N - 1`` :class:`PairEstimate`, pair k is frames ``(k, k+1)``.
        pair_ok: ``(N - 1,)`` bool.
    """

    poses: np.ndarray
    pairs: list[PairEstimate]
    pair_ok: np.ndarray

    def usable_targets(self) -> list[int]:
        """Target frames ``t`` in ``1 .. N-2`` whose pairs ``(t-1, t)`` and ``(t, t+1)`` are both ok."""
        return [t for t in range(1, len(self.poses) - 1) if self.pair_ok[t - 1] and self.pair_ok[t]]

    def summary(self) -> dict:
        """Counts and medians: pairs ok / dropped (by reason), parallax, inliers, speed, normal angle."""
        ok = [p for p in self.pairs if p.ok]

        def med(vals: list[float]) -> float | None:
            vals = [v for v in vals if math.isfinite(v)]
            return float(np.median(vals)) if vals else None

        return {
            "frames": int(len(self.poses)),
            "pairs": len(self.pairs),
            "pairs_ok": len(ok),
            "pairs_dropped": len(self.pairs) - len(ok),
            "dropped_reasons": dict(Counter(p.reason for p in self.pairs if not p.ok)),
            "usable_targets": len(self.usable_targets()),
            "median_parallax_px": med([p.parallax_px for p in self.pairs]),
            "median_inliers": med([float(p.inliers) for p in self.pairs]),
            "median_inlier_ratio": med([p.inlier_ratio for p in self.pairs]),
            "median_road_points": med([float(p.road_points) for p in ok]),
            "median_speed_m": med([p.scale for p in ok]),
            "median_normal_angle_deg": med([p.normal_angle_deg for p in ok]),
            "plane_models": dict(Counter(p.plane_model for p in ok)),
        }


_NAN3 = np.full(3, np.nan)


def failed_pair(reason: str, *, T: np.ndarray | None = None, inliers: int = 0, inlier_ratio: float = float("nan"),
          parallax: float = float("nan"), road_points: int = 0, normal: np.ndarray = _NAN3,
          angle: float = float("nan"), scale: float = float("nan"), plane_model: str | None = None,
          fitted_normal: np.ndarray = _NAN3) -> PairEstimate:
    return PairEstimate(T=np.eye(4) if T is None else T, ok=False, reason=reason, inliers=int(inliers),
                        inlier_ratio=float(inlier_ratio), parallax_px=float(parallax), road_points=int(road_points),
                        road_normal=np.asarray(normal, dtype=np.float64).copy(), normal_angle_deg=float(angle),
                        scale=float(scale), plane_model=plane_model,
                        fitted_normal=np.asarray(fitted_normal, dtype=np.float64).copy())
