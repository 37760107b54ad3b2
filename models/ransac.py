"""RANSAC road-plane fit and gamma from a depth map (numpy).

The paper's procedure (supplement, "Computing Gamma By Extracting the Road Plane Using
RANSAC"): back-project finite points within range inside the lower trapezoid
:data:`models.road_region.PAPER_ROAD_REGION`, draw
10,000 three-point hypotheses, keep the plane with the most inliers at 0.01 m, orient its
normal up, then ``gamma = (n . P + h_c) / d`` for every pixel. This implementation scores
all hypotheses at once (in chunks, one matrix product per chunk) and refines the winner by
total least squares on its inliers.

Convention:
    - OpenCV camera frame (x right, y down, z forward), pixel centres at integer ``(u, v)``,
      ``P = d * K^-1 [u, v, 1]`` with ``d`` the z-depth (m).
    - The fitted plane is ``n . P + h_c = 0`` with unit ``n`` flipped to agree with "up",
      ``[0, -1, 0]`` by default, so ``h_c > 0`` is the camera height above the road and
      ``h(P) = n . P + h_c`` is positive above the road (``docs/METHOD.md``).

Example:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> xz = rng.uniform([-5, 2], [5, 30], size=(500, 2))
    >>> pts = np.stack([xz[:, 0], np.full(500, 1.65), xz[:, 1]], axis=1)  # level road, y = 1.65
    >>> fit = fit_road_plane(pts, iterations=200, seed=0)
    >>> (np.round(fit.normal, 6) + 0.0).tolist(), round(fit.camera_height, 6)
    ([0.0, -1.0, 0.0], 1.65)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from models.checks import GeometryInputError
from models.geometry import LEVEL_NORMAL
from models.road_region import PAPER_ROAD_REGION

__all__ = [
    "RANSAC_ITERATIONS",
    "RANSAC_MAX_DEPTH",
    "RANSAC_THRESHOLD",
    "PlaneFit",
    "RansacGamma",
    "fit_road_plane",
    "gamma_from_depth_ransac",
    "pixel_points",
]

RANSAC_ITERATIONS = 10_000
"""Number of three-point hypotheses (paper)."""
RANSAC_THRESHOLD = 0.01
"""Inlier distance to the plane (m, paper)."""
RANSAC_MAX_DEPTH = 80.0
"""Points farther than this (m) are left out of the fit (paper: within 80 m)."""
_MAX_CHUNK_ELEMENTS = 4_000_000
"""Upper bound on points x hypotheses scored in one matrix product (memory ~16 MB float32)."""


@dataclass(frozen=True)
class PlaneFit:
    """A road plane ``n . P + h_c = 0`` fitted to points.

    Attributes:
        normal: ``(3,)`` unit normal, oriented so that ``normal . up > 0``.
        camera_height: ``h_c`` (m): the camera centre's signed distance above the plane.
        inliers: ``(N,)`` bool, points within the threshold of the final (refined) plane.
        inlier_ratio: ``inliers.mean()``.
    """

    normal: np.ndarray
    camera_height: float
    inliers: np.ndarray
    inlier_ratio: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """Height above the plane ``n . P + h_c`` (m) of ``(..., 3)`` points -> ``(...)``."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.camera_height

    def to_dict(self) -> dict[str, object]:
        """JSON-friendly summary (no per-point mask)."""
        return {
            "normal": [float(x) for x in self.normal],
            "camera_height": float(self.camera_height),
            "inlier_ratio": float(self.inlier_ratio),
            "inliers": int(self.inliers.sum()),
        }


@dataclass(frozen=True)
class RansacGamma:
    """Gamma of every pixel of a depth map relative to its RANSAC road plane.

    Attributes:
        gamma: ``(H, W)`` float64, ``(n . P + h_c) / d``; NaN where ``valid`` is False.
        valid: ``(H, W)`` bool, pixels with finite depth ``> 0`` (not limited to ``max_depth``,
            which only restricts the points the plane is fitted to).
        plane: the fitted :class:`PlaneFit` (its ``inliers`` index the ROI points).
    """

    gamma: np.ndarray
    valid: np.ndarray
    plane: PlaneFit


def _orient(normal: np.ndarray, offset: float, up: np.ndarray) -> tuple[np.ndarray, float]:
    return (-normal, -offset) if float(normal @ up) < 0 else (normal, offset)


def _tls_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane through ``(M, 3)`` points: unit ``n`` and ``c`` with n.P + c = 0."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    normal = vt[-1]
    return normal, -float(normal @ centroid)


def _score_hypotheses(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray, threshold: float) -> np.ndarray:
    """Inlier counts ``(K,)`` of planes ``normals (K, 3)``, ``offsets (K,)`` on ``points (M, 3)``."""
    m = points.shape[0]
    chunk = max(1, _MAX_CHUNK_ELEMENTS // max(m, 1))
    pts = points.astype(np.float32)
    counts = np.empty(normals.shape[0], dtype=np.int64)
    for s in range(0, normals.shape[0], chunk):
        dist = pts @ normals[s : s + chunk].T.astype(np.float32)  # M x k
        dist += offsets[s : s + chunk].astype(np.float32)
        counts[s : s + chunk] = (np.abs(dist) < threshold).sum(axis=0)
    return counts


def fit_road_plane(
    points: np.ndarray,
    iterations: int = RANSAC_ITERATIONS,
    threshold: float = RANSAC_THRESHOLD,
    seed: int = 0,
    *,
    up: tuple[float, float, float] | np.ndarray = LEVEL_NORMAL,
    max_score_points: int = 20_000,
    refine_rounds: int = 2,
    max_angle_deg: float | None = None,
) -> PlaneFit:
    """Fit the dominant plane of ``points`` with vectorised RANSAC, then refine it.

    All ``iterations`` triplets are drawn at once and scored by chunked matrix products on
    (at most) ``max_score_points`` randomly chosen points; the best hypothesis is refined by
    total least squares on its inliers among *all* points, ``refine_rounds`` times, keeping
    the refinement only while it does not lose inliers. With ``max_angle_deg`` only
    hypotheses whose normal lies within that angle of ``up`` compete (the road plane of pose
    estimation, near the mounting normal); the refinement is not constrained.

    Args:
        points: ``(N, 3)`` finite points (m) in the camera frame, ``N >= 3``.
        iterations: number of three-point hypotheses.
        threshold: inlier distance to the plane (m).
        seed: seed of the hypothesis sampler (the fit is deterministic given the seed).
        up: reference direction; the returned normal has ``normal . up > 0``.
        max_score_points: size of the random subset used to score hypotheses.
        refine_rounds: least-squares refinement rounds on the inliers.
        max_angle_deg: admissible hypotheses' angle to ``up`` (deg); None: every hypothesis.

    Return:
        :class:`PlaneFit` with ``inliers`` over all ``N`` points.

    Raises:
        GeometryInputError: wrong shape, fewer than 3 points, non-finite values, bad options,
            all sampled triplets degenerate (collinear points), or none within ``max_angle_deg``.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise GeometryInputError(f"points: expected shape (N, 3), got {pts.shape}")
    if pts.shape[0] < 3:
        raise GeometryInputError(f"points: need at least 3 points, got {pts.shape[0]}")
    if not np.isfinite(pts).all():
        raise GeometryInputError("points: contains inf or NaN")
    if iterations < 1 or not threshold > 0 or max_score_points < 3:
        raise GeometryInputError(
            f"iterations/threshold/max_score_points: must be >= 1, > 0, >= 3, got {iterations}, {threshold}, {max_score_points}"
        )
    up_v = np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    rng = np.random.default_rng(seed)
    n = pts.shape[0]
    sample = pts if n <= max_score_points else pts[rng.choice(n, max_score_points, replace=False)]

    idx = rng.integers(0, sample.shape[0], size=(iterations, 3))
    p1, p2, p3 = sample[idx[:, 0]], sample[idx[:, 1]], sample[idx[:, 2]]  # K x 3 each
    cross = np.cross(p2 - p1, p3 - p1)  # K x 3, |cross| = twice the triangle area
    norm = np.linalg.norm(cross, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        raise GeometryInputError("points: every sampled triplet is degenerate (collinear or repeated points)")
    normals = cross[ok] / norm[ok, None]
    offsets = -np.einsum("kj,kj->k", normals, p1[ok])  # n . P1 + c = 0
    if max_angle_deg is not None:
        cos_up = np.abs(normals @ up_v)  # the orientation of a hypothesis does not change its inliers
        admissible = cos_up >= math.cos(math.radians(max_angle_deg))
        if not admissible.any():
            raise GeometryInputError(f"points: no sampled plane within {max_angle_deg} deg of up")
        normals, offsets = normals[admissible], offsets[admissible]
    counts = _score_hypotheses(sample, normals, offsets, threshold)
    best = int(np.argmax(counts))
    normal, offset = normals[best], float(offsets[best])

    inliers = np.abs(pts @ normal + offset) < threshold
    for _ in range(refine_rounds):
        if inliers.sum() < 3:
            break
        cand_n, cand_c = _tls_plane(pts[inliers])
        cand_inliers = np.abs(pts @ cand_n + cand_c) < threshold
        if cand_inliers.sum() < inliers.sum():
            break
        normal, offset, inliers = cand_n, cand_c, cand_inliers

    normal, offset = _orient(normal, offset, up_v)
    return PlaneFit(normal=normal, camera_height=float(offset), inliers=inliers, inlier_ratio=float(inliers.mean()))


def pixel_points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project a z-depth map: ``P = d * K^-1 [u, v, 1]``.

    Args:
        depth: ``(H, W)`` z-depth (m).
        K: ``(3, 3)`` intrinsics in pixels of ``depth``.

    Return:
        ``(H, W, 3)`` points (m) in the camera frame.
    """
    depth = np.asarray(depth, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if depth.ndim != 2:
        raise GeometryInputError(f"depth: expected shape (H, W), got {depth.shape}")
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise GeometryInputError(f"K: expected finite (3, 3) intrinsics with fx, fy > 0, got shape {K.shape}")
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)  # H x W x 3
    rays = pix @ np.linalg.inv(K).T  # r_z = 1
    return rays * depth[..., None]


def gamma_from_depth_ransac(
    depth: np.ndarray,
    K: np.ndarray,
    valid: np.ndarray | None = None,
    roi: np.ndarray | None = None,
    *,
    max_depth: float = RANSAC_MAX_DEPTH,
    iterations: int = RANSAC_ITERATIONS,
    threshold: float = RANSAC_THRESHOLD,
    seed: int = 0,
    up: tuple[float, float, float] | np.ndarray = LEVEL_NORMAL,
) -> RansacGamma:
    """Gamma of a depth map through a RANSAC road-plane fit (GT gamma, depth-only baselines).

    Args:
        depth: ``(H, W)`` z-depth (m); 0, negative or non-finite means no depth (sparse LiDAR).
        K: ``(3, 3)`` intrinsics in pixels of ``depth``.
        valid: optional ``(H, W)`` bool, extra pixels to leave out everywhere.
        roi: ``(H, W)`` bool region the plane is fitted in; default
            :data:`models.road_region.PAPER_ROAD_REGION`.
        max_depth: points farther than this (m) are left out of the fit (they still get gamma).
        iterations, threshold, seed, up: see :func:`fit_road_plane`.

    Return:
        :class:`RansacGamma`.

    Raises:
        GeometryInputError: bad shapes, or fewer than 3 usable points in the ROI.

    Example:
        >>> import numpy as np
        >>> K = np.array([[100.0, 0, 32], [0, 100.0, 16], [0, 0, 1]])
        >>> v = np.arange(32, dtype=float)[:, None] * np.ones((1, 64))
        >>> depth = np.where(v > 16, 1.5 * 100.0 / np.maximum(v - 16, 1e-9), 0.0)  # level road
        >>> res = gamma_from_depth_ransac(depth, K, iterations=100)
        >>> round(res.plane.camera_height, 6), float(np.nanmax(np.abs(res.gamma))) < 1e-9
        (1.5, True)
    """
    depth = np.asarray(depth, dtype=np.float64)
    points = pixel_points(depth, K)
    h, w = depth.shape
    with np.errstate(invalid="ignore"):
        usable = np.isfinite(depth) & (depth > 0)
        in_range = usable & (depth <= max_depth)
    if valid is not None:
        if np.shape(valid) != depth.shape:
            raise GeometryInputError(f"valid: expected shape {depth.shape}, got {np.shape(valid)}")
        usable &= np.asarray(valid, dtype=bool)
    if roi is None:
        roi = PAPER_ROAD_REGION.mask(h, w)
    elif np.shape(roi) != depth.shape:
        raise GeometryInputError(f"roi: expected shape {depth.shape}, got {np.shape(roi)}")
    fit_pts = points[usable & in_range & np.asarray(roi, dtype=bool)]
    if fit_pts.shape[0] < 3:
        raise GeometryInputError(f"depth: only {fit_pts.shape[0]} usable points inside the ROI, need >= 3")
    plane = fit_road_plane(fit_pts, iterations, threshold, seed, up=up)
    gamma = np.full((h, w), np.nan)
    gamma[usable] = plane.height(points[usable]) / depth[usable]
    return RansacGamma(gamma=gamma, valid=usable, plane=plane)
