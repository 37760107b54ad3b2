"""The road plane of a frame pair in the units of ``|t| = 1``: a RANSAC plane of triangulated road
tracks whose normal is near the mounting normal, refined by dense photometric alignment of the road
through the plane homography; its height gives the pair's metric scale."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import cv2
import numpy as np

from adaptation.pose_estimation.config import PoseEstimationConfig
from adaptation.pose_estimation.two_view import angle_deg, triangulate
from models.camera import scale_intrinsics
from models.checks import GeometryInputError
from models.ransac import fit_road_plane
from models.road_region import RoadRegion

__all__ = ["RoadPlane", "pair_road_plane", "road_plane"]


class RoadPlane(NamedTuple):
    """A pair's road plane in frame a, in the unit of ``t``.

    Attributes:
        normal: ``(3,)`` unit up normal the scale is computed with.
        height: the camera's height above the plane (unit of ``t``).
        road_points: triangulated road tracks the sparse fit kept (0 without one).
        model: ``"free"`` or ``"mounting"`` (the dense alignment's choice), or ``"sparse"``.
        fitted_normal: ``(3,)`` the fitted (free or sparse) plane's normal; ``normal`` unless
            the mounting normal's plane replaced it.
    """

    normal: np.ndarray
    height: float
    road_points: int
    model: str
    fitted_normal: np.ndarray


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample ``(H, W, C)`` at float px ``x, y`` ``(M,)`` (caller keeps them inside) -> ``(M, C)``."""
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    return (img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x0 + 1] * fx * (1 - fy)
            + img[y0 + 1, x0] * (1 - fx) * fy + img[y0 + 1, x0 + 1] * fx * fy).astype(np.float64)


def _photometric_cost(A: np.ndarray, B: np.ndarray, Ks: np.ndarray, R: np.ndarray, t: np.ndarray, m: np.ndarray,
                      r: np.ndarray, Ia: np.ndarray) -> float:
    """Mean |I_b(H p) - I_a(p)| over pixels that land inside B and its scene (B is NaN outside
    it; inf if fewer than half do)."""
    y = r @ R.T - np.outer(r @ m, t)
    z = y[:, 2]
    ok = (z > 1e-6) & (-(r @ m) > 0)
    zs = np.where(ok, z, 1.0)
    qx = Ks[0, 0] * y[:, 0] / zs + Ks[0, 1] * y[:, 1] / zs + Ks[0, 2]
    qy = Ks[1, 1] * y[:, 1] / zs + Ks[1, 2]
    ok &= (qx >= 0) & (qx < B.shape[1] - 1) & (qy >= 0) & (qy < B.shape[0] - 1)
    if ok.sum() < max(50, 0.5 * ok.size):
        return float("inf")
    diff = np.abs(_bilinear(B[..., None], qx[ok], qy[ok])[:, 0] - Ia[ok])
    diff = diff[np.isfinite(diff)]
    return float(np.mean(diff)) if diff.size >= max(50, 0.5 * ok.size) else float("inf")


@dataclass(frozen=True)
class _Level:
    """One pyramid level of the dense alignment: frames, intrinsics, frame b with its gradients,
    and the textured road pixels of frame a (rays ``r``, ``r_z = 1``, and grey levels ``Ia``)."""

    A: np.ndarray
    B: np.ndarray
    Ks: np.ndarray
    stackB: np.ndarray  # (H, W, 3): I_b, dI_b/du, dI_b/dv
    r: np.ndarray  # (M, 3)
    Ia: np.ndarray  # (M,)


def _without_static(level: _Level, R: np.ndarray, t: np.ndarray, m: np.ndarray) -> _Level:
    """``level`` without the pixels that the unwarped frame b explains at least as well as the
    plane ``m`` does, in 5 x 5 windows (Monodepth2's auto-mask, for the plane): what keeps its
    place in the image while the road moves, a lead vehicle holding its distance, is not road."""
    H = level.Ks @ (R - np.outer(t, m)) @ np.linalg.inv(level.Ks)  # a px -> b px through the plane
    Hh, Ww = level.A.shape
    warped = cv2.warpPerspective(level.B, H, (Ww, Hh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    diff_warped, diff_unwarped = np.abs(warped - level.A), np.abs(level.B - level.A)
    # B is NaN on the camera's static mask: a window that holds any of it decides nothing (a NaN
    # fed to cv2.blur, a running sum, would spread down the whole column)
    finite = (np.isfinite(diff_warped) & np.isfinite(diff_unwarped)).astype(np.float32)
    err_warped = cv2.blur(np.nan_to_num(diff_warped, nan=0.0), (5, 5))
    err_unwarped = cv2.blur(np.nan_to_num(diff_unwarped, nan=0.0), (5, 5))
    p = level.r @ level.Ks.T  # the pixels themselves (r_z = 1)
    u, v = np.round(p[:, 0]).astype(np.int64), np.round(p[:, 1]).astype(np.int64)
    keep = (err_warped[v, u] < err_unwarped[v, u]) & (cv2.blur(finite, (5, 5))[v, u] == 1.0)
    return replace(level, r=level.r[keep], Ia=level.Ia[keep])


def _levels(ga: np.ndarray, gb: np.ndarray, K: np.ndarray, roi: np.ndarray, cfg: PoseEstimationConfig,
            scene: np.ndarray | None = None) -> list[_Level]:
    """The pyramid levels the alignment runs on, coarsest first (levels with under 50 pixels left
    out); frame b is NaN outside ``scene`` (and, through the pyramid and the gradients, next to it),
    so that no sample that lands on the camera's static mask counts."""
    pyr_a, pyr_b = [ga.astype(np.float32)], [np.where(scene, gb, np.nan).astype(np.float32) if scene is not None
                                             else gb.astype(np.float32)]
    for _ in range(cfg.dense_levels - 1):
        if min(pyr_a[-1].shape) < 32:
            break
        pyr_a.append(cv2.pyrDown(pyr_a[-1]))
        pyr_b.append(cv2.pyrDown(pyr_b[-1]))
    finest = next((i for i, im in enumerate(pyr_a) if im.shape[1] <= cfg.dense_max_width), len(pyr_a) - 1)
    H0, W0 = ga.shape
    levels = []
    for lev in range(len(pyr_a) - 1, finest - 1, -1):
        A, B = pyr_a[lev], pyr_b[lev]
        Hh, Ww = A.shape
        Ks = scale_intrinsics(K, (W0, H0), (Ww, Hh))
        roi_s = cv2.resize(roi.astype(np.uint8), (Ww, Hh), interpolation=cv2.INTER_NEAREST).astype(bool)
        gxA = cv2.Sobel(A, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
        gyA = cv2.Sobel(A, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
        stackB = np.stack([B, cv2.Sobel(B, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8),
                           cv2.Sobel(B, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)], axis=-1)
        v, u = np.nonzero(roi_s & (np.hypot(gxA, gyA) > cfg.dense_min_gradient))
        if u.size < 50:
            continue
        r = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64) @ np.linalg.inv(Ks).T
        levels.append(_Level(A=A, B=B, Ks=Ks, stackB=stackB, r=r, Ia=A[v, u].astype(np.float64)))
    return levels


def _start(level: _Level, R: np.ndarray, t: np.ndarray, inits: list[tuple[np.ndarray, float]],
           normal_ref: np.ndarray) -> np.ndarray | None:
    """``m = n / h`` of the candidate plane with the lowest photometric cost on ``level``: the
    ``inits`` and a log grid of heights (unit of t, |t| = 1) with the mounting normal."""
    grid = [(normal_ref, float(hh)) for hh in np.geomspace(0.05, 100.0, 48)]
    best = (np.inf, None)
    for n0, h0 in list(inits) + grid:
        c = _photometric_cost(level.A, level.B, level.Ks, R, t, n0 / h0, level.r, level.Ia)
        if c < best[0]:
            best = (c, n0 / h0)
    return best[1]


def _gauss_newton(levels: list[_Level], R: np.ndarray, t: np.ndarray, m: np.ndarray, basis: np.ndarray,
                  cfg: PoseEstimationConfig) -> np.ndarray | None:
    """Robust Gauss-Newton on ``m = n / h`` moving only along the columns of ``basis`` ``(3, k)``
    (the identity: a free plane; the mounting normal alone: its height), with gain and bias,
    coarse to fine; ``m`` or None when it runs out of pixels or diverges."""
    gain, bias = 1.0, 0.0
    for L in levels:
        Hh, Ww = L.A.shape
        fx, fy = L.Ks[0, 0], L.Ks[1, 1]
        r = L.r
        for _ in range(cfg.dense_iterations):
            inv_depth = -(r @ m)  # road z-depth d = 1 / (-m . r)
            ok = inv_depth * cfg.max_road_depth / np.linalg.norm(m) > 1.0  # d < max_road_depth * h
            y = r @ R.T - np.outer(r @ m, t)  # (R - t m^T) r, M x 3
            z = y[:, 2]
            ok &= z > 1e-6
            zs = np.where(ok, z, 1.0)
            qx = fx * y[:, 0] / zs + L.Ks[0, 1] * y[:, 1] / zs + L.Ks[0, 2]
            qy = fy * y[:, 1] / zs + L.Ks[1, 2]
            ok &= (qx >= 0) & (qx < Ww - 1) & (qy >= 0) & (qy < Hh - 1)
            if ok.sum() < 50:
                return None
            s3 = _bilinear(L.stackB, qx[ok], qy[ok])  # M' x 3: I_b, dI/du, dI/dv
            finite = np.isfinite(s3).all(axis=1)  # NaN: landed on the static mask
            if not finite.all():
                ok[np.flatnonzero(ok)] = finite
                s3 = s3[finite]
                if ok.sum() < 50:
                    return None
            Ib, yo, zo, ro = s3[:, 0], y[ok], z[ok], r[ok]
            dIdy = gain * (s3[:, 1:2] * np.stack([fx / zo, np.zeros_like(zo), -fx * yo[:, 0] / zo**2], 1)
                           + s3[:, 2:3] * np.stack([np.zeros_like(zo), fy / zo, -fy * yo[:, 1] / zo**2], 1))
            J_m = -(dIdy @ t)[:, None] * ro  # dy/dm = -t r^T
            J = np.concatenate([J_m @ basis, Ib[:, None], np.ones((Ib.size, 1))], axis=1)
            res = gain * Ib + bias - L.Ia[ok]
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
            k = basis.shape[1]
            step = basis @ dx[:k]
            m = m + step
            gain += float(dx[k])
            bias += float(dx[k + 1])
            if not np.isfinite(m).all() or not 0.5 < gain < 2.0:
                return None
            if np.linalg.norm(step) < 1e-4 * np.linalg.norm(m):
                break
    return m if np.linalg.norm(m) > 0 else None


def _refine_plane_dense(ga: np.ndarray, gb: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                        inits: list[tuple[np.ndarray, float]], roi: np.ndarray, normal_ref: np.ndarray,
                        cfg: PoseEstimationConfig,
                        scene: np.ndarray | None = None) -> tuple[np.ndarray, float, str, np.ndarray] | None:
    """Refine the road plane by dense photometric alignment through its homography.

    Minimises ``sum_p rho(g * I_b(proj(K (R - t m^T) K^-1 p)) + b - I_a(p))`` over road-trapezoid
    pixels ``p`` of frame a with texture, for ``m = n / h``, gain ``g`` and bias ``b``;
    Gauss-Newton with Tukey weights (4.685 x the residuals' MAD sigma; Huber, 1.345 sigma, with
    ``cfg.dense_tukey`` off), coarse to fine. A free plane (``m`` in 3-D) first, fitted a second
    time without what keeps its place in the image (``cfg.dense_static_mask``; a region that this
    leaves with too few pixels gives no plane, so the caller's wider region is tried); when its normal
    lies beyond ``cfg.max_normal_angle_deg`` of the mounting normal, the mounting normal's plane
    (its height alone) instead. Such a free fit is far more often a fit that wandered than a road
    that steep: on synthetic kitti-like drives whose road stays within 0.15 degrees of the
    mounting normal, free fits land 5 to 41 degrees off, while KITTI 04's 50 pairs all stay
    within the limit (median 0.9 degrees from the LiDAR plane) and are unchanged.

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
        scene: ``(H, W)`` bool, the pixels that show the scene (the camera's static mask left
            out; None: all): a sample of frame b outside it does not count.

    Return:
        ``(unit normal (3,), h, model, free_normal (3,))``: model ``"free"`` or ``"mounting"``,
        and the free plane's unit normal either way; or None when the alignment has too few
        pixels or diverges.
    """
    t = np.ravel(t)
    levels = _levels(ga, gb, K, roi, cfg, scene)
    if not levels:
        return None
    m0 = _start(levels[0], R, t, inits, normal_ref)
    if m0 is None:
        return None
    model, m = "free", _gauss_newton(levels, R, t, m0, np.eye(3), cfg)
    if m is None:
        return None
    if cfg.dense_static_mask:  # fit again without what the first plane shows to keep its place
        levels = [lev for lev in (_without_static(L, R, t, m) for L in levels) if lev.r.shape[0] >= 50]
        m = _gauss_newton(levels, R, t, m, np.eye(3), cfg) if levels else None
        if m is None:
            return None
    free_normal = m / float(np.linalg.norm(m))
    if angle_deg(free_normal, normal_ref) > cfg.max_normal_angle_deg:
        # from the start plane's height and from the free fit's: the better-fitting of the two
        # (one start alone lands in a wrong minimum now and then: a scale 1.95 x the truth)
        fin = levels[-1]
        fits = [f for f in (_gauss_newton(levels, R, t, normal_ref * float(start @ normal_ref), normal_ref[:, None], cfg)
                            for start in (m0, m)) if f is not None]
        if not fits:
            return None
        model, m = "mounting", min(fits, key=lambda f: _photometric_cost(fin.A, fin.B, fin.Ks, R, t, f, fin.r, fin.Ia))
    nm = float(np.linalg.norm(m))
    return m / nm, 1.0 / nm, model, free_normal


def road_plane(K: np.ndarray, R: np.ndarray, t: np.ndarray, pa: np.ndarray, pb: np.ndarray, roi: np.ndarray,
                normal_ref: np.ndarray, cfg: PoseEstimationConfig, ga: np.ndarray | None = None,
                gb: np.ndarray | None = None, scene: np.ndarray | None = None) -> RoadPlane | str:
    """Road plane in frame a from matched pixels and a pose (any scale of t): a
    :class:`RoadPlane`, or a failure reason (``scene``: as :func:`_refine_plane_dense`)."""
    h, w = roi.shape
    ui = np.clip(np.round(pa[:, 0]).astype(int), 0, w - 1)
    vi = np.clip(np.round(pa[:, 1]).astype(int), 0, h - 1)
    in_roi = roi[vi, ui]
    sparse = _sparse_plane(K, R, t, pa[in_roi], pb[in_roi], normal_ref, cfg) if in_roi.sum() >= 3 else None
    n_pts = 0 if sparse is None else sparse[2]
    if cfg.dense_refine and ga is not None and gb is not None:
        inits = [] if sparse is None else [(sparse[0], sparse[1])]
        dense = _refine_plane_dense(ga, gb, K, R, t, inits, roi, normal_ref, cfg, scene)
        if dense is not None:
            return RoadPlane(dense[0], dense[1], n_pts, dense[2], dense[3])
    if sparse is None or n_pts < cfg.min_road_points:
        return "few_road_points"
    return RoadPlane(sparse[0], sparse[1], n_pts, "sparse", sparse[0])


def pair_road_plane(K: np.ndarray, R: np.ndarray, t: np.ndarray, pa: np.ndarray, pb: np.ndarray, ga: np.ndarray,
                    gb: np.ndarray, normal_ref: np.ndarray, cfg: PoseEstimationConfig,
                    scene: np.ndarray | None = None) -> RoadPlane | str:
    """:func:`road_plane` of a frame pair in ``cfg.plane_region`` (the lane), and in the wider
    ``cfg.road_region`` when the lane gives none (too little texture there, or too few tracks):
    a :class:`RoadPlane`, or the wide region's failure reason. Both regions are limited to
    ``scene`` (``(H, W)`` bool, the pixels that show the scene; None: all)."""
    h, w = ga.shape

    def region(r: RoadRegion) -> np.ndarray:
        return r.mask(h, w) if scene is None else r.mask(h, w) & scene

    plane = road_plane(K, R, t, pa, pb, region(cfg.plane_region), normal_ref, cfg, ga, gb, scene)
    if isinstance(plane, str) and cfg.plane_region != cfg.road_region:
        plane = road_plane(K, R, t, pa, pb, region(cfg.road_region), normal_ref, cfg, ga, gb, scene)
    return plane


def _sparse_plane(K: np.ndarray, R: np.ndarray, t: np.ndarray, pa_r: np.ndarray, pb_r: np.ndarray, normal_ref: np.ndarray,
                  cfg: PoseEstimationConfig) -> tuple[np.ndarray, float, int] | None:
    """Plane of triangulated road tracks (constrained RANSAC) or None."""
    X, front = triangulate(K, R, t, pa_r, pb_r)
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
    try:  # the library's plane RANSAC, over planes near the mounting normal
        fit = fit_road_plane(X, cfg.plane_iterations, cfg.plane_threshold * h0, cfg.seed, up=normal_ref,
                             max_angle_deg=cfg.max_normal_angle_deg)
    except GeometryInputError:
        return None
    n, hc, count = fit.normal, fit.camera_height, int(fit.inliers.sum())
    if not hc > 0 or count < 3:
        return None
    return n, float(hc), count
