"""Metric relative poses of frame pairs and of whole clips (the public API)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace

import cv2
import numpy as np

from adaptation.pose_estimation.config import EstimatedPoses, PairEstimate, PoseEstimationConfig, failed_pair
from adaptation.pose_estimation.road_plane import pair_road_plane
from adaptation.pose_estimation.tracking import gray, road_roi, track
from adaptation.pose_estimation.two_view import angle_deg, check_inputs, rigid, rotation_angle_deg

__all__ = ["estimate_pair", "estimate_poses", "road_plane_from_pose"]

_ESSENTIAL_METHODS = {"usac_accurate": cv2.USAC_ACCURATE, "ransac": cv2.RANSAC}


def estimate_pair(
    frame_a: np.ndarray,
    frame_b: np.ndarray,
    K: np.ndarray,
    camera_height: float,
    normal_ref: np.ndarray,
    cfg: PoseEstimationConfig = PoseEstimationConfig(),
    static_mask: np.ndarray | None = None,
) -> PairEstimate:
    """Metric relative pose of frame a -> frame b from tracks, the essential matrix and the road.

    Args:
        frame_a: ``(H, W, 3)`` uint8 RGB, frame k (native resolution).
        frame_b: ``(H, W, 3)`` uint8 RGB, frame k+1.
        K: ``(3, 3)`` intrinsics (px of these frames).
        camera_height: camera height above the road (m), > 0.
        normal_ref: ``(3,)`` mounting normal (up) in the camera frame.
        cfg: thresholds.
        static_mask: ``(H, W)`` bool, True where the camera sees no scene (its bonnet, a logo:
            :meth:`models.static_mask.StaticMask.mask`): no corner and no road there.

    Return:
        :class:`PairEstimate`; ``T`` maps frame-a points to frame b, ``P_b = R P_a + t`` (m).
        Degenerate input (static, textureless, tiny, no road) gives ``ok=False`` with a reason,
        never an exception.

    Raises:
        ValueError: malformed arguments (shapes, K, normal, non-positive camera height).
    """
    K, n_ref = check_inputs(frame_a, frame_b, K, normal_ref)
    if not camera_height > 0:
        raise ValueError(f"camera_height: must be > 0, got {camera_height}")
    ga, gb = gray(frame_a), gray(frame_b)
    h, w = ga.shape
    if min(h, w) < cfg.min_image_side:
        return failed_pair("image_too_small")
    if static_mask is not None and np.shape(static_mask) != (h, w):
        raise ValueError(f"static_mask: expected the frames' size {(h, w)}, got {np.shape(static_mask)}")
    scene = None if static_mask is None else ~np.asarray(static_mask, dtype=bool)
    roi = road_roi(h, w, cfg) if scene is None else road_roi(h, w, cfg) & scene
    try:
        tracks = track(ga, gb, roi, cfg, scene)
    except cv2.error:
        return failed_pair("tracking_failed")
    if tracks is None:
        return failed_pair("textureless")
    pa, pb = tracks
    if pa.shape[0] < cfg.min_tracks:
        return failed_pair("few_tracks", parallax=float(np.median(np.linalg.norm(pb - pa, axis=1))) if len(pa) else float("nan"))
    flow = np.linalg.norm(pb - pa, axis=1)
    if float(np.median(flow)) < cfg.min_parallax_px:
        return failed_pair("static", parallax=float(np.median(flow)))

    try:
        cv2.setRNGSeed(cfg.seed)
        E, mask = cv2.findEssentialMat(pa, pb, K, method=_ESSENTIAL_METHODS[cfg.essential_estimator],
                                       prob=cfg.ransac_confidence, threshold=cfg.ransac_threshold_px)
        if E is None or E.shape != (3, 3):
            return failed_pair("essential_matrix", parallax=float(np.median(flow)))
        n_good, R, t, mask2 = cv2.recoverPose(E, pa, pb, K, mask=mask.copy())
    except cv2.error:
        return failed_pair("essential_matrix", parallax=float(np.median(flow)))
    inl = mask2.ravel() > 0
    n_inl = int(inl.sum())
    ratio = n_inl / pa.shape[0]
    t = t.ravel() / max(np.linalg.norm(t), 1e-12)
    parallax = float(np.median(flow[inl])) if n_inl else float(np.median(flow))
    T_dir = rigid(R, np.zeros(3))
    common = dict(T=T_dir, inliers=n_inl, inlier_ratio=ratio, parallax=parallax)
    if n_inl < cfg.min_inliers:
        return failed_pair("few_inliers", **common)
    if ratio < cfg.min_inlier_ratio:
        return failed_pair("low_inlier_ratio", **common)
    rot_flow = np.linalg.norm(pb[inl] - cv2.perspectiveTransform(pa[inl].reshape(-1, 1, 2), K @ R @ np.linalg.inv(K)).reshape(-1, 2), axis=1)
    if float(np.median(rot_flow)) < cfg.min_translation_parallax_px:
        return failed_pair("low_parallax", **common)
    if rotation_angle_deg(R) > cfg.max_rotation_deg:
        return failed_pair("implausible_rotation", **common)

    plane = pair_road_plane(K, R, t, pa[inl], pb[inl], ga, gb, n_ref, cfg, scene)
    if isinstance(plane, str):
        return failed_pair(plane, **common)
    n, road_pts, plane_model, fitted = plane.normal, plane.road_points, plane.model, plane.fitted_normal
    angle = angle_deg(fitted, n_ref)  # the fitted plane's (the mounting plane's is 0 by construction)
    scale = camera_height / plane.height
    T = rigid(R, t * scale)
    full = dict(T=T, inliers=n_inl, inlier_ratio=ratio, parallax=parallax, road_points=road_pts, normal=n,
                angle=angle, scale=scale, plane_model=plane_model, fitted_normal=fitted)
    if angle > cfg.max_normal_angle_deg and plane_model != "mounting":
        return failed_pair("road_normal", **full)
    if scale > cfg.max_speed:
        return failed_pair("implausible_speed", **full)
    return PairEstimate(T=T, ok=True, reason=None, inliers=n_inl, inlier_ratio=float(ratio), parallax_px=parallax,
                        road_points=road_pts, road_normal=n, normal_angle_deg=angle, scale=float(scale),
                        plane_model=plane_model, fitted_normal=np.asarray(fitted, dtype=np.float64))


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
    K, n_ref = check_inputs(frame_a, frame_b, K, normal_ref)
    T_ab = np.asarray(T_ab, dtype=np.float64)
    R, t = T_ab[:3, :3], T_ab[:3, 3]
    if T_ab.shape != (4, 4) or not np.isfinite(T_ab).all() or np.linalg.norm(t) < 1e-12:
        return None
    ga, gb = gray(frame_a), gray(frame_b)
    h, w = ga.shape
    if min(h, w) < cfg.min_image_side:
        return None
    roi = road_roi(h, w, cfg)
    try:
        tracks = track(ga, gb, roi, cfg)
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
    plane = pair_road_plane(K, R, tu, pa[keep], pb[keep], ga, gb, n_ref, cfg)
    if isinstance(plane, str):
        return None
    return plane.normal, float(plane.height * tn)


def estimate_poses(
    frames: Sequence[np.ndarray],
    K: np.ndarray,
    camera_height: float,
    normal_ref: np.ndarray,
    cfg: PoseEstimationConfig = PoseEstimationConfig(),
    progress: Callable[[int, int], None] | None = None,
    frame_gaps: Sequence[int] | None = None,
    static_mask: np.ndarray | None = None,
) -> EstimatedPoses:
    """Camera-to-world poses of a clip, chained from :func:`estimate_pair` on consecutive frames.

    Args:
        frames: ``N >= 2`` frames, each ``(H, W, 3)`` uint8 RGB at native resolution.
        K: ``(3, 3)`` intrinsics (px).
        camera_height: camera height above the road (m).
        normal_ref: ``(3,)`` mounting normal (up).
        cfg: thresholds.
        progress: called as ``progress(done_pairs, total_pairs)`` after each pair.
        frame_gaps: ``(N - 1,)`` frames of the recording each pair spans (keyframes: 1 or more;
            default 1 each): the speed check compares steps per recorded frame.
        static_mask: ``(H, W)`` bool, where the camera sees no scene (:func:`estimate_pair`).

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
        pairs.append(estimate_pair(frames[k], frames[k + 1], K, camera_height, normal_ref, cfg, static_mask))
        if progress is not None:
            progress(k + 1, n - 1)
    pairs = _drop_consistent_tilts(pairs, normal_ref, cfg)
    gaps = np.ones(n - 1) if frame_gaps is None else np.asarray(frame_gaps, float)
    pairs = _drop_inconsistent_speeds(pairs, cfg, gaps)
    if cfg.smooth_speeds:
        pairs = _smooth_speeds(pairs, cfg, gaps)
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
    return EstimatedPoses(poses=poses, pairs=pairs, pair_ok=ok)


def _drop_consistent_tilts(pairs: list[PairEstimate], normal_ref: np.ndarray,
                           cfg: PoseEstimationConfig) -> list[PairEstimate]:
    """Drop the mounting-normal fallbacks of a clip whose free fits agree on one tilt.

    Free fits that wander (a short baseline, weak road texture) scatter by many degrees from
    pair to pair, and the mounting normal's plane is the better scale. Free fits that agree to
    within ``cfg.consistent_tilt_deg`` of their mean see one real tilt beyond the limit: a
    mounting stated wrong, or a long grade. The mounting normal's plane would then bias every
    scale (KITTI 04 with the pitch stated 4 degrees wrong and a 3-degree limit: scale error
    0.25 against 0.04), so those pairs are dropped as before, with reason ``"road_normal"``.
    """
    idx = [i for i, p in enumerate(pairs) if p.ok and p.plane_model == "mounting"]
    if len(idx) < 3:
        return pairs
    fitted = np.stack([pairs[i].fitted_normal for i in idx])
    mean = fitted.sum(axis=0) / np.linalg.norm(fitted.sum(axis=0))
    if float(np.median([angle_deg(f, mean) for f in fitted])) > cfg.consistent_tilt_deg:
        return pairs
    out = list(pairs)
    for i in idx:
        out[i] = replace(pairs[i], ok=False, reason="road_normal", road_normal=pairs[i].fitted_normal)
    return out


def _drop_inconsistent_speeds(pairs: list[PairEstimate], cfg: PoseEstimationConfig,
                              gaps: np.ndarray) -> list[PairEstimate]:
    """Drop pairs whose metric step is out of line with the clip's speed profile: a car's speed
    changes smoothly, a road plane that locked onto the wrong height does not, and such
    lock-ons come in runs of neighbouring pairs as often as alone (synthetic kitti-like drives:
    four consecutive pairs 1.4-1.7x the true step at the start of a clip).

    Speeds are steps per recorded frame (a pair's scale over its ``gaps`` entry: keyframe pairs
    span different numbers of frames), placed at the pair's mid-time in recorded frames. For
    each ok pair, the ok pairs within ``cfg.speed_window`` pairs of it (itself included, at
    least 5) choose a straight line in log speed (steady acceleration): of the lines through
    two of them, the one with the least squared residual truncated at
    ``cfg.max_speed_deviation`` (relative; MSAC). The pair is dropped (reason
    ``"inconsistent_speed"``) when it is off that line by more than the tolerance and the line
    is within it for more than half of the window: a run of wrong pairs is outvoted while the
    right ones are the majority, and a minority can never drop the rest.
    """
    speed, times, ok = _speed_profile(pairs, gaps)
    log_tol = math.log1p(cfg.max_speed_deviation)
    out = list(pairs)
    for i, idx in _speed_windows(ok, cfg.speed_window):
        t, y = times[idx], np.log(speed[idx])
        a, b = np.triu_indices(idx.size, k=1)
        slope = (y[b] - y[a]) / (t[b] - t[a])
        resid = np.abs(y[None, :] - (y[a][:, None] + slope[:, None] * (t[None, :] - t[a][:, None])))  # lines x pairs
        # MSAC (truncated squares), not a vote count: a steep line can take one wrong pair along
        # with all the right ones at the edge of the tolerance and outvote the true profile
        on_line = resid[np.argmin((np.minimum(resid, log_tol) ** 2).sum(axis=1))] <= log_tol
        if 2 * on_line.sum() <= idx.size:
            continue  # no majority: a scatter this wide is not one wrong run
        if not on_line[idx == i][0]:
            out[i] = replace(pairs[i], ok=False, reason="inconsistent_speed")
    return out


def _speed_profile(pairs: list[PairEstimate], gaps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ok pairs' speeds (metric step per recorded frame), their mid-times in recorded frames
    and the mask of pairs that have one."""
    speed = np.array([p.scale if p.ok else np.nan for p in pairs]) / gaps
    ok = np.array([p.ok for p in pairs], dtype=bool) & np.isfinite(speed) & (speed > 0)
    return speed, np.cumsum(gaps) - gaps / 2.0, ok


def _speed_windows(ok: np.ndarray, window: int) -> Iterator[tuple[int, np.ndarray]]:
    """Each ok pair's index with the indices of the ok pairs within ``window`` pairs of it (itself
    included); pairs with fewer than 5 such neighbours are left out: too few to fit a line."""
    for i in np.flatnonzero(ok):
        lo, hi = max(0, i - window), min(ok.size, i + window + 1)
        idx = lo + np.flatnonzero(ok[lo:hi])
        if idx.size >= 5:
            yield int(i), idx


def _smooth_speeds(pairs: list[PairEstimate], cfg: PoseEstimationConfig, gaps: np.ndarray) -> list[PairEstimate]:
    """Each ok pair's metric step replaced by the clip's local speed profile at its mid-time.

    A pair's road-plane scale is noisy (KITTI 04: 4.9 % sd from pair to pair) while a car's
    speed changes smoothly, so the ok pairs within ``cfg.speed_window`` pairs (at least 5, the
    pair itself included) fit a straight line in log speed by iteratively reweighted least
    squares (five rounds of Huber weights at 1.345 x the residuals' MAD sigma, then five of
    Tukey's biweight at 4.685 sigma, so that a pair far off the line stops counting), and the
    pair takes the line's value at its own time; its direction and rotation are unchanged. Pairs with fewer
    neighbours keep their own scale. Runs after :func:`_drop_inconsistent_speeds`, so a
    lock-on run is gone before it can pull the line.
    """
    speed, times, ok = _speed_profile(pairs, gaps)
    out = list(pairs)
    for i, idx in _speed_windows(ok, cfg.speed_window):
        X = np.stack([np.ones(idx.size), times[idx] - times[i]], axis=1)
        y = np.log(speed[idx])
        w = np.ones(idx.size)
        for it in range(10):
            beta = np.linalg.lstsq(X * np.sqrt(w)[:, None], y * np.sqrt(w), rcond=None)[0]
            res = np.abs(y - X @ beta)
            sigma = 1.4826 * float(np.median(res)) + 1e-9
            if it < 5:  # Huber from least squares, then Tukey: a locked-on pair gets no weight
                w = np.minimum(1.0, 1.345 * sigma / np.maximum(res, 1e-12))
            else:
                w = np.clip(1.0 - (res / (4.685 * sigma)) ** 2, 0.0, None) ** 2
        scale = float(math.exp(beta[0]) * gaps[i])
        T = pairs[i].T.copy()
        T[:3, 3] *= scale / pairs[i].scale
        out[i] = replace(pairs[i], T=T, scale=scale)
    return out
