"""Where the estimated speed's bias comes from: the road-plane scale with parts of the pose swapped
for the ground truth's.

    python benchmarks/pose_scale_sources.py

For every pair that ``estimate_pair`` passes: its own metric step (``estimated``), then the
road plane (``pair_road_plane``, the estimator's fit, here on all the pair's tracks since the swapped
poses have no inlier set of their own) refitted with the true rotation, with the true
translation direction, and with both true (the plane fit alone). Each gives a metric step
``camera_height / h``; the report is its ratio to the true step (mean, median, sd). For
comparison, ``estimated_plain_ransac`` is the estimator's own step with
``essential_estimator="ransac"`` (the plain RANSAC essential matrix it used before USAC),
``estimated_trapezoid_plane`` the same with the road plane fitted in the whole road trapezoid
(``plane_region = road_region``, as before the lane region), and
``estimated_clip`` the steps of ``estimate_poses`` over the whole clip (what adaptation uses:
the pairs with the clip's speed checks), ``estimated_clip_smoothed`` the same with the
sliding-window scale refinement (``smooth_speeds``, off by default). Sets: KITTI odometry 04 (all 51 frames, full resolution) and the
synthetic kitti-like drive (world seed 100, 24 frames at 640x192).
Writes benchmarks/results/pose_scale_sources.json.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from benchmarks_common import KITTI, RESULTS, synthetic_clip, write_json

from adaptation.data.clips import Clip, read_clip
from adaptation.pose_estimation import PoseEstimationConfig, estimate_pair, estimate_poses
from adaptation.pose_estimation.road_plane import pair_road_plane
from adaptation.pose_estimation.tracking import gray, road_roi, track


def _step(clip: Clip, k: int) -> float:
    """The true metric step of pair ``k`` (m)."""
    return float(np.linalg.norm((np.linalg.inv(clip.poses[k + 1]) @ clip.poses[k])[:3, 3]))


def ratios(clip: Clip, cfg: PoseEstimationConfig) -> dict[str, dict[str, float]]:
    frames = [clip.load_image(i) for i in range(len(clip))]
    n_ref = clip.normal_ref if clip.normal_ref is not None else np.array([0.0, -1.0, 0.0])
    found: dict[str, list[float]] = {"estimated": [], "estimated_plain_ransac": [], "estimated_trapezoid_plane": [],
                                     "true_rotation": [], "true_direction": [], "true_pose": []}
    for name, clip_cfg in (("estimated_clip", cfg), ("estimated_clip_smoothed", replace(cfg, smooth_speeds=True))):
        est = estimate_poses(frames, clip.K, clip.camera_height, n_ref, clip_cfg)
        found[name] = [p.scale / _step(clip, k) for k, p in enumerate(est.pairs) if p.ok]
    plain = replace(cfg, essential_estimator="ransac")
    trapezoid = replace(cfg, plane_region=cfg.road_region)
    for k in range(len(frames) - 1):
        for name, other in (("estimated_plain_ransac", plain), ("estimated_trapezoid_plane", trapezoid)):
            old = estimate_pair(frames[k], frames[k + 1], clip.K, clip.camera_height, n_ref, other)
            if old.ok:
                found[name].append(old.scale / _step(clip, k))
        pair = estimate_pair(frames[k], frames[k + 1], clip.K, clip.camera_height, n_ref, cfg)
        if not pair.ok:
            continue
        T_gt = np.linalg.inv(clip.poses[k + 1]) @ clip.poses[k]
        step = _step(clip, k)
        ga, gb = gray(frames[k]), gray(frames[k + 1])
        roi = road_roi(*ga.shape, cfg)
        pa, pb = track(ga, gb, roi, cfg)
        R_e, t_e = pair.T[:3, :3], pair.T[:3, 3] / np.linalg.norm(pair.T[:3, 3])
        R_g, t_g = T_gt[:3, :3], T_gt[:3, 3] / step
        found["estimated"].append(pair.scale / step)
        poses = {"true_rotation": (R_g, t_e), "true_direction": (R_e, t_g), "true_pose": (R_g, t_g)}
        for name, (R, t) in poses.items():
            plane = pair_road_plane(clip.K, R, t, pa, pb, ga, gb, n_ref, cfg)
            if not isinstance(plane, str):
                found[name].append(clip.camera_height / plane.height / step)
    return {name: {"pairs": len(v), "mean": float(np.mean(v)), "median": float(np.median(v)), "sd": float(np.std(v))}
            for name, v in found.items() if v}


def main() -> None:
    cfg = PoseEstimationConfig()
    out = {"kitti-odometry-04": ratios(read_clip(KITTI), cfg),
           "kitti-like-seed100": ratios(synthetic_clip(Path("runs/bench-data"), "kitti-like", 24, 100, 640, 192), cfg)}
    write_json(RESULTS / "pose_scale_sources.json", out)
    for name, rows in out.items():
        for pose, r in rows.items():
            print(f"{name:20s} {pose:22s} {r['pairs']:3d} pairs: speed ratio mean {r['mean']:.4f} median {r['median']:.4f} "
                  f"sd {r['sd']:.4f}")


if __name__ == "__main__":
    main()
