"""Where in the image the road plane is fitted, and what it does to the metric scale.

    python benchmarks/pose_plane_region.py

Each pair's metric scale is ``camera_height / h`` of its road plane
(``adaptation.pose_estimation.road_plane.pair_road_plane``). This runs the whole estimator
(``estimate_poses``) with the plane fitted in road regions of three bottom widths (the paper's
trapezoid, bottom 1.0 W; 0.6 W, the shipped ``LANE_ROAD_REGION``; 0.5 W), each falling back to the
whole trapezoid, and in the lane without the plane's auto-mask
(``PoseEstimationConfig.dense_static_mask`` off; the three regions have it on), and reports the
speed ratio ``|t_est| / |t_gt|`` over the ok pairs (mean, median, sd, and the scale error
``|ratio - 1|`` median and p90) with the dropped pairs' reasons, pooled over a set's world seeds,
per seed (``per_world_seed``) and as mean and sample sd over the seeds (``over_world_seeds``). Sets:
KITTI odometry 04 (51 frames, full resolution), the nine synthetic rigs (world seeds 0-2, 12
frames at 640x192; the queue: keyframes of 41 frames, world seeds 100-102, as adaptation picks
them). The diagnosis row ``kitti_true_pose_lidar_road``: with KITTI's true poses, the plane
fitted in the whole trapezoid (auto-mask off, as first measured) with and without the pixels
that the frame's LiDAR puts more than 10 cm off its road plane (dilated 9 px).

Writes benchmarks/results/lane-plane/plane_regions.json.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from benchmarks_common import KITTI, RESULTS, synthetic_clip, write_json
from report.numbers import mean_std

from adaptation.data.clips import Clip, read_clip
from adaptation.keyframes import KeyframeConfig
from adaptation.pose_estimation import PoseEstimationConfig, estimate_poses
from adaptation.pose_estimation.road_plane import road_plane
from adaptation.pose_estimation.tracking import gray, road_roi, track
from adaptation.synthetic import DOMAINS
from adaptation.triplets import keyframe_indices
from models.ransac import fit_road_plane, pixel_points
from models.road_region import RoadRegion

BASE = PoseEstimationConfig()
VARIANTS = {
    "trapezoid": replace(BASE, plane_region=BASE.road_region),
    "lane": BASE,
    "lane-0.5": replace(BASE, plane_region=RoadRegion(top=0.55, top_width=0.2, bottom_width=0.5)),
    "lane-without-auto-mask": replace(BASE, dense_static_mask=False),
}
CACHE = Path("/tmp/gfm-pose-benchmark")


def _step(clip: Clip, a: int, b: int) -> float:
    return float(np.linalg.norm((np.linalg.inv(clip.poses[b]) @ clip.poses[a])[:3, 3]))


def _stats(ratios: list[float], reasons: Counter, pairs: int) -> dict[str, object]:
    r = np.asarray(ratios)
    err = np.abs(r - 1.0)
    return {"pairs": pairs, "pairs_ok": int(r.size), "dropped_reasons": dict(reasons),
            **({"mean": float(r.mean()), "median": float(np.median(r)), "sd": float(r.std()),
                "scale_error_median": float(np.median(err)), "scale_error_p90": float(np.percentile(err, 90))}
               if r.size else {})}


def _clip_ratios(clip: Clip, keys: list[int], cfg: PoseEstimationConfig) -> tuple[list[float], Counter[str], int]:
    """One clip's speed ratios over its ok pairs, the dropped pairs' reasons and its pair count."""
    n_ref = clip.normal_ref if clip.normal_ref is not None else np.array([0.0, -1.0, 0.0])
    est = estimate_poses([clip.load_image(i) for i in keys], clip.K, clip.camera_height, n_ref, cfg,
                         frame_gaps=np.diff(keys))
    ratios = [p.scale / _step(clip, keys[k], keys[k + 1]) for k, p in enumerate(est.pairs) if p.ok]
    return ratios, Counter(p.reason for p in est.pairs if not p.ok), len(est.pairs)


def speed_ratios(clips: list[tuple[Clip, list[int]]], cfg: PoseEstimationConfig) -> dict[str, object]:
    """The estimator's speed ratios over ``clips`` (each with the frames it estimates on), pooled;
    with several clips (world seeds) also each one's and the spread of those over the seeds
    (mean and sample sd of each figure)."""
    per_clip = [_clip_ratios(clip, keys, cfg) for clip, keys in clips]
    pooled = _stats([r for ratios, _, _ in per_clip for r in ratios], sum((c for _, c, _ in per_clip), Counter()),
                    sum(n for _, _, n in per_clip))
    if len(per_clip) < 2:
        return pooled
    seeds = [_stats(*one) for one in per_clip]
    spread = {}
    for key in ("mean", "scale_error_median", "scale_error_p90"):
        mean, sd, n = mean_std([float(s.get(key, math.nan)) for s in seeds])  # the report's mean and sample sd
        if n >= 2:
            spread[key] = {"mean": mean, "sd": sd}
    return {**pooled, "per_world_seed": seeds, "over_world_seeds": spread}


def _off_road(clip: Clip, i: int, tolerance_m: float = 0.10) -> np.ndarray:
    """``(H, W)`` pixels near a LiDAR return more than ``tolerance_m`` off the frame's LiDAR road plane."""
    depth = clip.load_ground_truth(i).depth
    H, W = depth.shape
    v, u = np.nonzero(depth > 0)
    X = pixel_points(depth, clip.K)[v, u]
    road = (v > 0.55 * H) & (X[:, 2] < 20) & (np.abs(u - W / 2) < 0.25 * W)
    plane = fit_road_plane(X[road], 500, 0.05, 0, up=np.array([0.0, -1.0, 0.0]), max_angle_deg=10)
    off = np.zeros((H, W), np.uint8)
    far = np.abs(plane.height(X)) > tolerance_m
    off[v[far], u[far]] = 1
    return cv2.dilate(off, np.ones((9, 9), np.uint8)).astype(bool)


def kitti_lidar_diagnosis(clip: Clip, cfg: PoseEstimationConfig) -> dict[str, object]:
    """The plane's speed ratio with KITTI's true poses, in the trapezoid with and without what is off the road."""
    n_ref = np.array([0.0, -1.0, 0.0])
    found: dict[str, list[float]] = {"trapezoid": [], "trapezoid_without_lidar_off_road": []}
    for k in range(len(clip) - 1):
        ga, gb = gray(clip.load_image(k)), gray(clip.load_image(k + 1))
        T = np.linalg.inv(clip.poses[k + 1]) @ clip.poses[k]
        step = float(np.linalg.norm(T[:3, 3]))
        roi = road_roi(*ga.shape, cfg)
        pa, pb = track(ga, gb, roi, cfg)
        for name, region in (("trapezoid", roi), ("trapezoid_without_lidar_off_road", roi & ~_off_road(clip, k))):
            plane = road_plane(clip.K, T[:3, :3], T[:3, 3] / step, pa, pb, region, n_ref, cfg, ga, gb)
            if not isinstance(plane, str):
                found[name].append(clip.camera_height / plane.height / step)
    return {name: _stats(v, Counter(), len(clip) - 1) for name, v in found.items()}


def main() -> None:
    kitti = read_clip(KITTI)
    sets: dict[str, list[tuple[Clip, list[int]]]] = {"kitti-odometry-04": [(kitti, list(range(len(kitti))))]}
    for domain in DOMAINS:
        if domain == "queued-traffic":  # the car creeps: consecutive frames barely move
            clips = [synthetic_clip(Path("runs/bench-data"), domain, 41, seed, 640, 192) for seed in (100, 101, 102)]
            sets[domain] = [(c, keyframe_indices([c.load_image(i) for i in range(len(c))], KeyframeConfig()))
                            for c in clips]
        else:
            sets[domain] = [(c, list(range(len(c))))
                            for c in (synthetic_clip(CACHE, domain, 12, seed, 640, 192) for seed in (0, 1, 2))]
    out: dict[str, object] = {"variants": {name: {"plane_region": vars(cfg.plane_region),
                                                  "dense_static_mask": cfg.dense_static_mask}
                                           for name, cfg in VARIANTS.items()}, "sets": {}}
    for name, clips in sets.items():
        out["sets"][name] = {variant: speed_ratios(clips, cfg) for variant, cfg in VARIANTS.items()}
        for variant, row in out["sets"][name].items():
            print(f"{name:20s} {variant:22s} ok {row['pairs_ok']:3d}/{row['pairs']:3d} mean {row.get('mean', float('nan')):.4f} "
                  f"scale error {row.get('scale_error_median', float('nan')):.3f} / {row.get('scale_error_p90', float('nan')):.3f} "
                  f"{row['dropped_reasons']}", flush=True)
    # as first measured, before the auto-mask: the verges' pull alone
    out["kitti_true_pose_lidar_road"] = kitti_lidar_diagnosis(kitti, VARIANTS["lane-without-auto-mask"])
    print(out["kitti_true_pose_lidar_road"])
    write_json(RESULTS / "lane-plane" / "plane_regions.json", out)


if __name__ == "__main__":
    main()
