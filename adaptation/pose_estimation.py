"""Metric relative poses from two-view geometry and the road plane (numpy + OpenCV).

For clips that come without poses. Per consecutive pair of frames ``(k, k+1)``:

1. **Tracks**: Shi-Tomasi corners on the whole frame plus extra, lower-quality corners in
   the lower road trapezoid (road texture is weak; the plane needs points there), tracked
   into frame ``k+1`` with pyramidal Lucas-Kanade and kept only if the backward track
   returns within ``fb_max_error_px``.
2. **Rotation and translation direction**: ``cv2.findEssentialMat`` (RANSAC, threshold in
   px at native resolution) and ``cv2.recoverPose`` (cheirality). OpenCV's ``(R, t)`` map a
   point of the first camera into the second, ``P_{k+1} = R P_k + t``, which is exactly the
   project's relative pose target -> source with target ``k`` and source ``k+1``.
3. **Metric scale from the road**: essential-matrix inliers in the road trapezoid are
   triangulated with ``|t| = 1``; a vectorised three-point RANSAC keeps only plane
   hypotheses whose up normal lies within ``max_normal_angle_deg`` of the mounting normal.
   That sparse plane (and a log grid of heights with the mounting normal, for roads with
   too few corners) seeds a dense refinement: the road trapezoid of frame k is aligned to
   frame k+1 through the plane homography ``H = K (R - t m^T) K^-1``, ``m = n / h``
   (Gauss-Newton on m plus gain/bias, Tukey weights, coarse to fine), which uses every
   textured road pixel instead of ~100 corners. The fitted height ``h`` is in units of
   ``|t|``; ``scale = camera_height / h`` metres per unit.
4. **Quality test**: enough tracks, enough parallax (a static pair fails with reason
   ``"static"``), enough inliers and inlier ratio, enough road points, road normal within
   tolerance of the mounting normal, plausible rotation and speed. A pair that fails is
   returned with ``ok=False`` and a ``reason``; :func:`estimate_poses` bridges it with the
   nearest good pair's motion (constant velocity) and flags it.

Convention:
    ``docs/METHOD.md``. OpenCV camera frame (x right, y down, z forward), pixel centres
    at integer coordinates, K in pixels of the given frames. Road normal ``n`` is unit and
    points UP (a level camera has ``n = [0, -1, 0]``); the road plane is ``n . P + h_c = 0``.
    Relative pose of a pair: ``T`` (4, 4) with ``P_{k+1} = R P_k + t`` (t in metres).
    Clip poses: camera-to-world (4, 4); ``T_w_{k+1} = T_w_k @ inv(T_k)``, equivalently
    ``T_k = inv(T_w_{k+1}) @ T_w_k``. Frame 0 is the world frame.

Example:
    >>> import numpy as np
    >>> cfg = PoseEstimationConfig()
    >>> blank = np.zeros((96, 320, 3), np.uint8)
    >>> K = np.array([[200.0, 0, 160], [0, 200.0, 48], [0, 0, 1]])
    >>> est = estimate_pair(blank, blank, K, 1.65, np.array([0.0, -1.0, 0.0]), cfg)
    >>> est.ok, est.reason, est.T.shape
    (False, 'textureless', (4, 4))
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from models.ransac import lower_trapezoid_roi

__all__ = [
    "EstimatedPoses",
    "PairEstimate",
    "PoseEstimationConfig",
    "estimate_pair",
    "estimate_poses",
    "road_plane_from_pose",
]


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
        min_tracks: fewer surviving tracks -> ``"textureless"`` / ``"few_tracks"``.
        min_parallax_px: median track length below this -> ``"static"`` (checked before the
            essential matrix, which is undefined without translation).
        min_translation_parallax_px: median rotation-compensated flow of the inliers
            (``|p_{k+1} - K R K^-1 p_k|``) below this -> ``"low_parallax"`` (pure rotation).
        min_inliers: essential-matrix inliers (after cheirality) below this -> ``"few_inliers"``.
        min_inlier_ratio: inliers / tracks below this -> ``"low_inlier_ratio"``.
        roi_top, roi_top_width, roi_bottom_width: lower road trapezoid
            (:func:`models.ransac.lower_trapezoid_roi` fractions).
        max_road_depth: road points farther than this many camera heights are not used
            (their triangulated depth is too noisy).
        min_road_points: plane inliers below this -> ``"few_road_points"``.
        plane_threshold: plane RANSAC inlier distance as a fraction of the camera height
            (0.03 is 5 cm at 1.65 m; unit free, since the triangulation has ``|t| = 1``).
        plane_iterations: plane RANSAC hypotheses.
        max_normal_angle_deg: road normal vs mounting normal; hypotheses beyond it are
            discarded and a final normal beyond it -> ``"road_normal"``. 5 degrees, the gate's
            normal limit (``GateConfig.max_normal_deg``): on KITTI 04 it keeps 50 of 50 pairs
            against 46 at 3 degrees with the same errors, and with the mounting pitch stated 4
            degrees wrong 49 of 50 against 11 (``benchmarks/pose_normal_limit.py``).
        dense_refine: refine the plane ``m = n / h`` by dense photometric alignment of the
            road trapezoid through the plane homography (coarse to fine, Gauss-Newton, Huber,
            with a gain/bias brightness model). Uses every textured road pixel instead of the
            ~100 tracked corners; on KITTI 04 with its GT poses it cuts the spread of the
            fitted camera height from ~8 % to ~2 %.
        dense_levels: pyramid levels of the dense alignment.
        dense_iterations: Gauss-Newton iterations per level.
        dense_max_width: the finest level used is the first whose width is <= this (px);
            finer levels cost time and, measured on KITTI, add no accuracy.
        dense_tukey: Tukey (redescending) instead of Huber weights in the dense alignment.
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
    min_tracks: int = 40
    min_parallax_px: float = 1.0
    min_translation_parallax_px: float = 0.5
    min_inliers: int = 30
    min_inlier_ratio: float = 0.3
    roi_top: float = 0.55
    roi_top_width: float = 0.4
    roi_bottom_width: float = 1.0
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
        normal_angle_deg: angle between road_normal and the mounting normal (deg; NaN if none).
        scale: metres per unit of the essential-matrix translation (= |t| in m; NaN if none).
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
        road_normals: ``(N, 3)`` per-frame unit road normal in that frame's camera, averaged
            from the adjacent ok pairs (pair k's normal for frame k, pair k-1's normal
            rotated into frame k); NaN rows where neither is ok.
    """

    poses: np.ndarray
    pairs: list[PairEstimate]
    pair_ok: np.ndarray
    road_normals: np.ndarray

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
        }


# ---------------------------------------------------------------------- helpers
_NAN3 = np.full(3, np.nan)


def _fail(reason: str, *, T: np.ndarray | None = None, inliers: int = 0, inlier_ratio: float = float("nan"),
          parallax: float = float("nan"), road_points: int = 0, normal: np.ndarray = _NAN3,
          angle: float = float("nan"), scale: float = float("nan")) -> PairEstimate:
    return PairEstimate(T=np.eye(4) if T is None else T, ok=False, reason=reason, inliers=int(inliers),
                        inlier_ratio=float(inlier_ratio), parallax_px=float(parallax), road_points=int(road_points),
                        road_normal=np.asarray(normal, dtype=np.float64).copy(), normal_angle_deg=float(angle),
                        scale=float(scale))


def _rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def _check_inputs(frame_a: np.ndarray, frame_b: np.ndarray, K: np.ndarray, normal_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(frame_a), np.asarray(frame_b)
    if a.ndim not in (2, 3) or a.shape != b.shape:
        raise ValueError(f"frames: expected two (H, W, 3) images of one size, got {a.shape} and {b.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K: expected finite (3, 3) intrinsics with fx, fy > 0, got {K.shape}")
    n = np.asarray(normal_ref, dtype=np.float64).reshape(-1)
    if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
        raise ValueError(f"normal_ref: expected a finite non-zero (3,) vector, got {np.shape(normal_ref)}")
    return K, n / np.linalg.norm(n)


def _gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 3:
        return cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def _roi(h: int, w: int, cfg: PoseEstimationConfig) -> np.ndarray:
    return lower_trapezoid_roi(h, w, cfg.roi_top, cfg.roi_top_width, cfg.roi_bottom_width)


def _track(ga: np.ndarray, gb: np.ndarray, roi: np.ndarray, cfg: PoseEstimationConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """Corners of ``ga`` tracked into ``gb``: ``(M, 2)`` and ``(M, 2)`` px, or None if no corner."""
    pts = []
    c_all = cv2.goodFeaturesToTrack(ga, cfg.max_corners, cfg.corner_quality, cfg.min_corner_distance_px, blockSize=5)
    if c_all is not None:
        pts.append(c_all.reshape(-1, 2))
    c_road = cv2.goodFeaturesToTrack(ga, cfg.road_max_corners, cfg.road_corner_quality, cfg.min_corner_distance_px,
                                     mask=roi.astype(np.uint8) * 255, blockSize=5)
    if c_road is not None:
        pts.append(c_road.reshape(-1, 2))
    if not pts:
        return None
    p0 = np.concatenate(pts).astype(np.float32)
    # drop near-duplicates between the two corner sets (same integer pixel)
    _, keep = np.unique(np.round(p0).astype(np.int64), axis=0, return_index=True)
    p0 = p0[np.sort(keep)].reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    win = (cfg.lk_window_px, cfg.lk_window_px)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(ga, gb, p0, None, winSize=win, maxLevel=cfg.lk_levels, criteria=crit)
    if p1 is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    p0r, st2, _ = cv2.calcOpticalFlowPyrLK(gb, ga, p1, None, winSize=win, maxLevel=cfg.lk_levels, criteria=crit)
    fb = np.linalg.norm((p0r - p0).reshape(-1, 2), axis=1)
    h, w = ga.shape
    q = p1.reshape(-1, 2)
    inside = (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    good = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < cfg.fb_max_error_px) & inside
    return p0.reshape(-1, 2)[good].astype(np.float64), q[good].astype(np.float64)


def _triangulate(K: np.ndarray, R: np.ndarray, t: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(M, 3)`` in frame a (in the unit of t) and a bool mask of those in front of both cameras."""
    P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = K @ np.hstack([R, t.reshape(3, 1)])
    X = cv2.triangulatePoints(P0, P1, pa.T.astype(np.float64), pb.T.astype(np.float64))  # 4 x M
    with np.errstate(divide="ignore", invalid="ignore"):
        Xa = (X[:3] / X[3]).T
    Xb = Xa @ R.T + t.reshape(1, 3)
    front = np.isfinite(Xa).all(axis=1) & (Xa[:, 2] > 0) & (Xb[:, 2] > 0)
    return Xa, front


def _constrained_plane_ransac(points: np.ndarray, normal_ref: np.ndarray, max_angle_deg: float, threshold: float,
                              iterations: int, seed: int) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Vectorised three-point RANSAC over planes whose up normal is within ``max_angle_deg`` of ``normal_ref``.

    Args:
        points: ``(M, 3)`` points.
        normal_ref: ``(3,)`` unit up reference.
        max_angle_deg: admissible hypotheses (deg).
        threshold: inlier distance (units of the points).
        iterations: hypotheses drawn.
        seed: sampler seed.

    Return:
        ``(normal (3,), h, inliers (M,) bool)`` with plane ``normal . P + h = 0`` (normal up,
        refined by total least squares on the inliers), or None if no admissible hypothesis.
    """
    m = points.shape[0]
    if m < 3:
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, m, size=(iterations, 3))
    p1, p2, p3 = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    cross = np.cross(p2 - p1, p3 - p1)  # K x 3
    norm = np.linalg.norm(cross, axis=1)
    ok = norm > 1e-12
    normals = cross[ok] / norm[ok, None]
    normals *= np.where(normals @ normal_ref < 0, -1.0, 1.0)[:, None]  # orient up
    adm = normals @ normal_ref >= math.cos(math.radians(max_angle_deg))
    if not adm.any():
        return None
    normals = normals[adm]
    offsets = -np.einsum("kj,kj->k", normals, p1[ok][adm])
    dist = np.abs(points @ normals.T + offsets[None, :])  # M x K
    counts = (dist < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    n, c = normals[best], float(offsets[best])
    inl = np.abs(points @ n + c) < threshold
    for _ in range(2):
        if inl.sum() < 3:
            break
        cen = points[inl].mean(axis=0)
        _, _, vt = np.linalg.svd(points[inl] - cen, full_matrices=False)
        cn = vt[-1] * (1.0 if vt[-1] @ normal_ref >= 0 else -1.0)
        cc = -float(cn @ cen)
        cinl = np.abs(points @ cn + cc) < threshold
        if cinl.sum() < inl.sum():
            break
        n, c, inl = cn, cc, cinl
    return n, c, inl


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample ``(H, W, C)`` at float px ``x, y`` ``(M,)`` (caller keeps them inside) -> ``(M, C)``."""
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x0 + 1] * fx * (1 - fy)
            + img[y0 + 1, x0] * (1 - fx) * fy + img[y0 + 1, x0 + 1] * fx * fy).astype(np.float64)


def _level_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Intrinsics after resizing ``(W, H)`` -> ``(W', H')`` (pixel-centre convention of cv2.resize)."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    Ks = K.astype(np.float64).copy()
    Ks[0, 0] *= sx
    Ks[0, 1] *= sx
    Ks[1, 1] *= sy
    Ks[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    Ks[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return Ks


def _photometric_cost(A: np.ndarray, B: np.ndarray, Ks: np.ndarray, R: np.ndarray, t: np.ndarray, m: np.ndarray,
                      r: np.ndarray, Ia: np.ndarray) -> float:
    """Mean |I_b(H p) - I_a(p)| over pixels that land inside B (inf if fewer than half do)."""
    y = r @ R.T - np.outer(r @ m, t)
    z = y[:, 2]
    ok = (z > 1e-6) & (-(r @ m) > 0)
    zs = np.where(ok, z, 1.0)
    qx = Ks[0, 0] * y[:, 0] / zs + Ks[0, 1] * y[:, 1] / zs + Ks[0, 2]
    qy = Ks[1, 1] * y[:, 1] / zs + Ks[1, 2]
    ok &= (qx >= 0) & (qx < B.shape[1] - 1) & (qy >= 0) & (qy < B.shape[0] - 1)
    if ok.sum() < max(50, 0.5 * ok.size):
        return float("inf")
    Ib = _bilinear(B[..., None], qx[ok], qy[ok])[:, 0]
    return float(np.mean(np.abs(Ib - Ia[ok])))


def _refine_plane_dense(ga: np.ndarray, gb: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                        inits: list[tuple[np.ndarray, float]], roi: np.ndarray, normal_ref: np.ndarray,
                        cfg: PoseEstimationConfig) -> tuple[np.ndarray, float] | None:
    """Refine the road plane by dense photometric alignment through its homography.

    Minimises ``sum_p rho(g * I_b(proj(K (R - t m^T) K^-1 p)) + b - I_a(p))`` over road-trapezoid
    pixels ``p`` of frame a with texture, for ``m = n / h`` (3), gain ``g`` and bias ``b``;
    Gauss-Newton with Huber weights (scale 1.345 x the residuals' MAD sigma), coarse to fine.

    Args:
        ga, gb: ``(H, W)`` uint8 grey frames a and b.
        K: ``(3, 3)`` intrinsics of ga (px).
        R, t: relative pose a -> b (t in any unit; h comes back in that unit).
        inits: candidate initial planes ``(normal (3,), h)`` (e.g. the sparse fit); a log grid
            of heights with ``normal_ref`` is always added, and the candidate with the lowest
            mean absolute photometric residual on the coarsest level starts Gauss-Newton.
        normal_ref: ``(3,)`` unit mounting normal (up).
        roi: ``(H, W)`` bool road trapezoid.
        cfg: dense_* settings and ``max_road_depth``.

    Return:
        ``(unit normal (3,), h)`` or None when the alignment has too few pixels or diverges.
    """
    t = np.ravel(t)
    pyr_a, pyr_b = [ga.astype(np.float32)], [gb.astype(np.float32)]
    for _ in range(cfg.dense_levels - 1):
        if min(pyr_a[-1].shape) < 32:
            break
        pyr_a.append(cv2.pyrDown(pyr_a[-1]))
        pyr_b.append(cv2.pyrDown(pyr_b[-1]))
    finest = next((i for i, im in enumerate(pyr_a) if im.shape[1] <= cfg.dense_max_width), len(pyr_a) - 1)
    gain, bias = 1.0, 0.0
    H0, W0 = ga.shape
    # height grid in the unit of t: |t| = 1 is the speed, camera_height / speed spans [1/max_speed-ish, 100]
    grid = [(normal_ref, float(hh)) for hh in np.geomspace(0.05, 100.0, 48)]
    m = None
    last = None
    for lev in range(len(pyr_a) - 1, finest - 1, -1):
        A, B = pyr_a[lev], pyr_b[lev]
        Hh, Ww = A.shape
        Ks = _level_intrinsics(K, (W0, H0), (Ww, Hh))
        roi_s = cv2.resize(roi.astype(np.uint8), (Ww, Hh), interpolation=cv2.INTER_NEAREST).astype(bool)
        gxA = cv2.Sobel(A, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
        gyA = cv2.Sobel(A, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
        stackB = np.stack([B, cv2.Sobel(B, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8),
                           cv2.Sobel(B, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)], axis=-1)  # H x W x 3
        v, u = np.nonzero(roi_s & (np.hypot(gxA, gyA) > cfg.dense_min_gradient))
        if u.size < 50:
            continue
        Ia = A[v, u].astype(np.float64)
        r = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64) @ np.linalg.inv(Ks).T  # M x 3, r_z = 1
        fx, fy = Ks[0, 0], Ks[1, 1]
        if m is None:  # coarsest level: pick the best starting plane
            best = (np.inf, None)
            for n0, h0 in list(inits) + grid:
                c = _photometric_cost(A, B, Ks, R, t, n0 / h0, r, Ia)
                if c < best[0]:
                    best = (c, n0 / h0)
            if best[1] is None:
                return None
            m = best[1]
        for _ in range(cfg.dense_iterations):
            inv_depth = -(r @ m)  # road z-depth d = 1 / (-m . r)
            ok = inv_depth * cfg.max_road_depth / np.linalg.norm(m) > 1.0  # d < max_road_depth * h
            y = r @ R.T - np.outer(r @ m, t)  # (R - t m^T) r, M x 3
            z = y[:, 2]
            ok &= z > 1e-6
            zs = np.where(ok, z, 1.0)
            qx = fx * y[:, 0] / zs + Ks[0, 1] * y[:, 1] / zs + Ks[0, 2]
            qy = fy * y[:, 1] / zs + Ks[1, 2]
            ok &= (qx >= 0) & (qx < Ww - 1) & (qy >= 0) & (qy < Hh - 1)
            if ok.sum() < 50:
                return None
            s3 = _bilinear(stackB, qx[ok], qy[ok])  # M' x 3: I_b, dI/du, dI/dv
            Ib, yo, zo, ro = s3[:, 0], y[ok], z[ok], r[ok]
            dIdy = gain * (s3[:, 1:2] * np.stack([fx / zo, np.zeros_like(zo), -fx * yo[:, 0] / zo**2], 1)
                           + s3[:, 2:3] * np.stack([np.zeros_like(zo), fy / zo, -fy * yo[:, 1] / zo**2], 1))
            J = np.concatenate([-(dIdy @ t)[:, None] * ro, Ib[:, None], np.ones((Ib.size, 1))], axis=1)  # dy/dm = -t r^T
            res = gain * Ib + bias - Ia[ok]
            sigma = 1.4826 * float(np.median(np.abs(res - np.median(res)))) + 1e-6
            if cfg.dense_tukey:  # redescending: pixels off the road plane (cars, curbs) get no weight
                w = np.clip(1.0 - (res / (4.685 * sigma)) ** 2, 0.0, None) ** 2
            else:  # Huber
                w = np.where(np.abs(res) <= 1.345 * sigma, 1.0, 1.345 * sigma / np.maximum(np.abs(res), 1e-12))
            A_n = J.T @ (J * w[:, None])
            try:
                dx = -np.linalg.solve(A_n + 1e-6 * np.diag(np.diag(A_n)), J.T @ (w * res))
            except np.linalg.LinAlgError:
                return None
            last = A_n
            m = m + dx[:3]
            gain += float(dx[3])
            bias += float(dx[4])
            if not np.isfinite(m).all() or not 0.5 < gain < 2.0:
                return None
            if np.linalg.norm(dx[:3]) < 1e-4 * np.linalg.norm(m):
                break
    nm = float(np.linalg.norm(m))
    if not nm > 0 or last is None:
        return None
    n_out = m / nm
    return n_out, 1.0 / nm


def _road_plane(K: np.ndarray, R: np.ndarray, t: np.ndarray, pa: np.ndarray, pb: np.ndarray, roi: np.ndarray,
                normal_ref: np.ndarray, cfg: PoseEstimationConfig, ga: np.ndarray | None = None,
                gb: np.ndarray | None = None) -> tuple[np.ndarray, float, int] | str:
    """Road plane in frame a from matched pixels and a pose (any scale of t).

    Return:
        ``(unit up normal (3,), height in the unit of t, road points)`` or a failure reason.
    """
    h, w = roi.shape
    ui = np.clip(np.round(pa[:, 0]).astype(int), 0, w - 1)
    vi = np.clip(np.round(pa[:, 1]).astype(int), 0, h - 1)
    in_roi = roi[vi, ui]
    sparse = _sparse_plane(K, R, t, pa[in_roi], pb[in_roi], normal_ref, cfg) if in_roi.sum() >= 3 else None
    n_pts = 0 if sparse is None else sparse[2]
    if cfg.dense_refine and ga is not None and gb is not None:
        inits = [] if sparse is None else [(sparse[0], sparse[1])]
        dense = _refine_plane_dense(ga, gb, K, R, t, inits, roi, normal_ref, cfg)
        if dense is not None:
            return dense[0], dense[1], n_pts
    if sparse is None or n_pts < cfg.min_road_points:
        return "few_road_points"
    return sparse[0], sparse[1], n_pts


def _sparse_plane(K: np.ndarray, R: np.ndarray, t: np.ndarray, pa_r: np.ndarray, pb_r: np.ndarray, normal_ref: np.ndarray,
                  cfg: PoseEstimationConfig) -> tuple[np.ndarray, float, int] | None:
    """Plane of triangulated road tracks (constrained RANSAC) or None."""
    X, front = _triangulate(K, R, t, pa_r, pb_r)
    X = X[front]
    if X.shape[0] < 3:
        return None
    h0 = float(np.median(-(X @ normal_ref)))  # rough camera height (unit of t)
    if not h0 > 0:
        return None
    near = (X[:, 2] < cfg.max_road_depth * h0) & (-(X @ normal_ref) > 0)
    X = X[near]
    if X.shape[0] < 3:
        return None
    fit = _constrained_plane_ransac(X, normal_ref, cfg.max_normal_angle_deg, cfg.plane_threshold * h0,
                                    cfg.plane_iterations, cfg.seed)
    if fit is None:
        return None
    n, hc, inl = fit
    count = int(inl.sum())
    if not hc > 0 or count < 3:
        return None
    return n, float(hc), count


# ---------------------------------------------------------------------- public API
def estimate_pair(
    frame_a: np.ndarray,
    frame_b: np.ndarray,
    K: np.ndarray,
    camera_height: float,
    normal_ref: np.ndarray,
    cfg: PoseEstimationConfig = PoseEstimationConfig(),
) -> PairEstimate:
    """Metric relative pose of frame a -> frame b from tracks, the essential matrix and the road.

    Args:
        frame_a: ``(H, W, 3)`` uint8 RGB, frame k (native resolution).
        frame_b: ``(H, W, 3)`` uint8 RGB, frame k+1.
        K: ``(3, 3)`` intrinsics (px of these frames).
        camera_height: camera height above the road (m), > 0.
        normal_ref: ``(3,)`` mounting normal (up) in the camera frame.
        cfg: thresholds.

    Return:
        :class:`PairEstimate`; ``T`` maps frame-a points to frame b, ``P_b = R P_a + t`` (m).
        Degenerate input (static, textureless, tiny, no road) gives ``ok=False`` with a reason,
        never an exception.

    Raises:
        ValueError: malformed arguments (shapes, K, normal, non-positive camera height).
    """
    K, n_ref = _check_inputs(frame_a, frame_b, K, normal_ref)
    if not camera_height > 0:
        raise ValueError(f"camera_height: must be > 0, got {camera_height}")
    ga, gb = _gray(frame_a), _gray(frame_b)
    h, w = ga.shape
    if min(h, w) < cfg.min_image_side:
        return _fail("image_too_small")
    roi = _roi(h, w, cfg)
    try:
        tracks = _track(ga, gb, roi, cfg)
    except cv2.error:
        return _fail("tracking_failed")
    if tracks is None:
        return _fail("textureless")
    pa, pb = tracks
    if pa.shape[0] < cfg.min_tracks:
        return _fail("few_tracks", parallax=float(np.median(np.linalg.norm(pb - pa, axis=1))) if len(pa) else float("nan"))
    flow = np.linalg.norm(pb - pa, axis=1)
    if float(np.median(flow)) < cfg.min_parallax_px:
        return _fail("static", parallax=float(np.median(flow)))

    try:
        cv2.setRNGSeed(cfg.seed)
        E, mask = cv2.findEssentialMat(pa, pb, K, method=cv2.RANSAC, prob=cfg.ransac_confidence,
                                       threshold=cfg.ransac_threshold_px)
        if E is None or E.shape != (3, 3):
            return _fail("essential_matrix", parallax=float(np.median(flow)))
        n_good, R, t, mask2 = cv2.recoverPose(E, pa, pb, K, mask=mask.copy())
    except cv2.error:
        return _fail("essential_matrix", parallax=float(np.median(flow)))
    inl = mask2.ravel() > 0
    n_inl = int(inl.sum())
    ratio = n_inl / pa.shape[0]
    t = t.ravel() / max(np.linalg.norm(t), 1e-12)
    parallax = float(np.median(flow[inl])) if n_inl else float(np.median(flow))
    T_dir = _rigid(R, np.zeros(3))
    common = dict(T=T_dir, inliers=n_inl, inlier_ratio=ratio, parallax=parallax)
    if n_inl < cfg.min_inliers:
        return _fail("few_inliers", **common)
    if ratio < cfg.min_inlier_ratio:
        return _fail("low_inlier_ratio", **common)
    rot_flow = np.linalg.norm(pb[inl] - cv2.perspectiveTransform(pa[inl].reshape(-1, 1, 2), K @ R @ np.linalg.inv(K)).reshape(-1, 2), axis=1)
    if float(np.median(rot_flow)) < cfg.min_translation_parallax_px:
        return _fail("low_parallax", **common)
    if _rotation_angle_deg(R) > cfg.max_rotation_deg:
        return _fail("implausible_rotation", **common)

    plane = _road_plane(K, R, t, pa[inl], pb[inl], roi, n_ref, cfg, ga, gb)
    if isinstance(plane, str):
        return _fail(plane, **common)
    n, h_unit, road_pts = plane
    angle = _angle_deg(n, n_ref)
    scale = camera_height / h_unit
    T = _rigid(R, t * scale)
    full = dict(T=T, inliers=n_inl, inlier_ratio=ratio, parallax=parallax, road_points=road_pts, normal=n,
                angle=angle, scale=scale)
    if angle > cfg.max_normal_angle_deg:
        return _fail("road_normal", **full)
    if scale > cfg.max_speed:
        return _fail("implausible_speed", **full)
    return PairEstimate(T=T, ok=True, reason=None, inliers=n_inl, inlier_ratio=float(ratio), parallax_px=parallax,
                        road_points=road_pts, road_normal=n, normal_angle_deg=angle, scale=float(scale))


def road_plane_from_pose(
    frame_a: np.ndarray,
    frame_b: np.ndarray,
    K: np.ndarray,
    T_ab: np.ndarray,
    normal_ref: np.ndarray,
    cfg: PoseEstimationConfig = PoseEstimationConfig(),
) -> tuple[np.ndarray, float] | None:
    """Road plane of frame a from road points triangulated with a GIVEN relative pose.

    Tracks are filtered by their epipolar (Sampson) distance to the given pose's essential
    matrix (``ransac_threshold_px``), then the road plane is fitted as in :func:`estimate_pair`.

    Args:
        frame_a, frame_b: ``(H, W, 3)`` uint8 RGB frames k and k+1.
        K: ``(3, 3)`` intrinsics (px).
        T_ab: ``(4, 4)`` frame a -> frame b, ``P_b = R P_a + t`` (any metric, e.g. metres).
        normal_ref: ``(3,)`` mounting normal (up).
        cfg: thresholds.

    Return:
        ``(unit up normal (3,) in frame a, camera height in the metric of T_ab)``, or None
        (too little texture or parallax, no admissible road plane).
    """
    K, n_ref = _check_inputs(frame_a, frame_b, K, normal_ref)
    T_ab = np.asarray(T_ab, dtype=np.float64)
    R, t = T_ab[:3, :3], T_ab[:3, 3]
    if T_ab.shape != (4, 4) or not np.isfinite(T_ab).all() or np.linalg.norm(t) < 1e-12:
        return None
    ga, gb = _gray(frame_a), _gray(frame_b)
    h, w = ga.shape
    if min(h, w) < cfg.min_image_side:
        return None
    roi = _roi(h, w, cfg)
    try:
        tracks = _track(ga, gb, roi, cfg)
    except cv2.error:
        return None
    if tracks is None or tracks[0].shape[0] < cfg.min_tracks:
        return None
    pa, pb = tracks
    tn = np.linalg.norm(t)
    tu = t / tn
    E = np.array([[0, -tu[2], tu[1]], [tu[2], 0, -tu[0]], [-tu[1], tu[0], 0]]) @ R
    F = np.linalg.inv(K).T @ E @ np.linalg.inv(K)
    xa = np.concatenate([pa, np.ones((len(pa), 1))], axis=1)
    xb = np.concatenate([pb, np.ones((len(pb), 1))], axis=1)
    Fx = xa @ F.T
    Ftx = xb @ F
    num = np.einsum("ij,ij->i", xb, Fx) ** 2
    den = Fx[:, 0] ** 2 + Fx[:, 1] ** 2 + Ftx[:, 0] ** 2 + Ftx[:, 1] ** 2
    keep = num / np.maximum(den, 1e-18) < cfg.ransac_threshold_px**2
    plane = _road_plane(K, R, tu, pa[keep], pb[keep], roi, n_ref, cfg, ga, gb)
    if isinstance(plane, str):
        return None
    n, h_unit, _ = plane
    return n, float(h_unit * tn)


def estimate_poses(
    frames: Sequence[np.ndarray],
    K: np.ndarray,
    camera_height: float,
    normal_ref: np.ndarray,
    cfg: PoseEstimationConfig = PoseEstimationConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> EstimatedPoses:
    """Camera-to-world poses of a clip, chained from :func:`estimate_pair` on consecutive frames.

    Args:
        frames: ``N >= 2`` frames, each ``(H, W, 3)`` uint8 RGB at native resolution.
        K: ``(3, 3)`` intrinsics (px).
        camera_height: camera height above the road (m).
        normal_ref: ``(3,)`` mounting normal (up).
        cfg: thresholds.
        progress: called as ``progress(done_pairs, total_pairs)`` after each pair.

    Return:
        :class:`EstimatedPoses` (frame 0 is the world frame; failed pairs bridged and flagged).

    Raises:
        ValueError: fewer than 2 frames, or malformed arguments.
    """
    n = len(frames)
    if n < 2:
        raise ValueError(f"frames: need at least 2, got {n}")
    pairs: list[PairEstimate] = []
    for k in range(n - 1):
        pairs.append(estimate_pair(frames[k], frames[k + 1], K, camera_height, normal_ref, cfg))
        if progress is not None:
            progress(k + 1, n - 1)
    ok = np.array([p.ok for p in pairs], dtype=bool)
    rel = []
    for k, p in enumerate(pairs):
        if p.ok:
            rel.append(p.T)
            continue
        prev = [j for j in range(k - 1, -1, -1) if ok[j]]
        nxt = [j for j in range(k + 1, n - 1) if ok[j]]
        j = prev[0] if prev else (nxt[0] if nxt else None)
        rel.append(np.eye(4) if j is None else pairs[j].T)  # constant velocity bridge
    poses = np.empty((n, 4, 4))
    poses[0] = np.eye(4)
    for k, T in enumerate(rel):
        poses[k + 1] = poses[k] @ np.linalg.inv(T)
    normals = np.full((n, 3), np.nan)
    for i in range(n):
        acc = np.zeros(3)
        if i < n - 1 and ok[i]:
            acc += pairs[i].road_normal
        if i > 0 and ok[i - 1]:
            acc += pairs[i - 1].T[:3, :3] @ pairs[i - 1].road_normal  # normal of frame i-1 rotated into frame i
        if np.linalg.norm(acc) > 0:
            normals[i] = acc / np.linalg.norm(acc)
    return EstimatedPoses(poses=poses, pairs=pairs, pair_ok=ok, road_normals=normals)
