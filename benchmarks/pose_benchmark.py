"""Benchmark of adaptation.pose_estimation: estimated vs ground-truth relative poses.

Per consecutive pair ``(k, k+1)`` of a clip (errors over the pairs that pass the quality test):

- rotation error (deg): angle of ``R_est^T R_gt``;
- translation-direction error (deg): angle between ``t_est`` and ``t_gt``;
- scale error: ``| |t_est| - |t_gt| | / |t_gt|`` (t in metres);
- road-normal error (deg): the pair's road normal (frame k) vs the synthetic world's exact
  normal, or, on KITTI, vs the normal of a RANSAC plane fitted to frame k's LiDAR road points
  (``models.ransac.gamma_from_depth_ransac``, lower trapezoid ROI, 10,000 iterations, 1 cm);
- step error of the chained trajectory (all pairs, failed ones bridged): relative error of
  ``|C_{k+1} - C_k|``.

Ground truth: ``T_gt = inv(T_w_{k+1}) @ T_w_k`` from the clip's camera-to-world poses
(``P_{k+1} = R P_k + t``, METHOD.md). Sets: KITTI odometry 04 (51 frames, camera height
1.65 m, level mounting) and the synthetic domains low-pitched-bumpy, high-wide-potholes and
kitti-like, 3 seeds each. KITTI sanity: the camera height that KITTI's own GT poses imply
(``road_plane_from_pose`` with the GT relative pose) and the LiDAR plane's height.

Usage:
    python benchmarks/pose_benchmark.py [--frames 12] [--seeds 0 1 2] [--width 640 --height 192]

Writes benchmarks/results/poses.json and prints a markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks_common import KITTI, RESULTS, synthetic_clip, write_json

from adaptation.data.clips import Clip, read_clip
from adaptation.pose_estimation import PoseEstimationConfig, estimate_poses, road_plane_from_pose
from models.ransac import gamma_from_depth_ransac

DOMAINS = ("low-pitched-bumpy", "high-wide-potholes", "kitti-like")


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))))


def _rot_err(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0))))


def evaluate_clip(clip: Clip, gt_normals: list[np.ndarray | None], cfg: PoseEstimationConfig) -> dict:
    """Estimate the clip's poses and compare them pair by pair with its GT poses."""
    frames = [clip.load_image(i) for i in range(len(clip))]
    n_ref = clip.normal_ref if clip.normal_ref is not None else np.array([0.0, -1.0, 0.0])
    t0 = time.perf_counter()
    est = estimate_poses(frames, clip.K, clip.camera_height, n_ref, cfg)
    seconds = time.perf_counter() - t0
    rows = []
    for k, p in enumerate(est.pairs):
        T_gt = np.linalg.inv(clip.poses[k + 1]) @ clip.poses[k]
        T_chain = np.linalg.inv(est.poses[k + 1]) @ est.poses[k]
        row = {"pair": k, "ok": p.ok, "reason": p.reason,
               "gt_step_m": float(np.linalg.norm(T_gt[:3, 3])),
               "step_error": float(abs(np.linalg.norm(T_chain[:3, 3]) - np.linalg.norm(T_gt[:3, 3]))
                                   / np.linalg.norm(T_gt[:3, 3]))}
        if p.ok:
            row.update(rotation_deg=_rot_err(p.T[:3, :3], T_gt[:3, :3]),
                       translation_dir_deg=_angle(p.T[:3, 3], T_gt[:3, 3]),
                       scale_error=float(abs(p.scale - np.linalg.norm(T_gt[:3, 3])) / np.linalg.norm(T_gt[:3, 3])),
                       normal_deg=_angle(p.road_normal, gt_normals[k]) if gt_normals[k] is not None else None)
        rows.append(row)
    return {"pairs": rows, "summary": est.summary(), "seconds_per_pair": seconds / len(est.pairs)}


def _stats(rows: list[dict], key: str) -> dict[str, float | None]:
    v = np.array([r[key] for r in rows if r.get(key) is not None], dtype=np.float64)
    if v.size == 0:
        return {"median": None, "p90": None}
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90))}


def aggregate(results: list[dict]) -> dict:
    rows = [r for res in results for r in res["pairs"]]
    reasons: dict[str, int] = {}
    for r in rows:
        if not r["ok"]:
            reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    return {
        "pairs": len(rows), "pairs_ok": sum(r["ok"] for r in rows), "dropped_reasons": reasons,
        **{k: _stats(rows, k) for k in ("rotation_deg", "translation_dir_deg", "scale_error", "normal_deg", "step_error")},
        "seconds_per_pair": float(np.mean([res["seconds_per_pair"] for res in results])),
    }


def kitti(cfg: PoseEstimationConfig) -> dict:
    clip = read_clip(KITTI)
    lidar = []
    for i in range(len(clip)):
        gt = clip.load_ground_truth(i)
        lidar.append(None if gt is None else gamma_from_depth_ransac(gt.depth, clip.K, seed=i).plane)
    res = evaluate_clip(clip, [None if p is None else p.normal for p in lidar], cfg)
    # sanity: the camera height implied by KITTI's own GT poses (road points triangulated with them)
    heights = []
    for k in range(len(clip) - 1):
        T_gt = np.linalg.inv(clip.poses[k + 1]) @ clip.poses[k]
        r = road_plane_from_pose(clip.load_image(k), clip.load_image(k + 1), clip.K, T_gt, clip.normal_ref, cfg)
        if r is not None:
            heights.append(r[1])
    lidar_h = [p.camera_height for p in lidar if p is not None]
    res["sanity"] = {
        "stated_camera_height_m": clip.camera_height,
        "gt_pose_road_height_m": {"median": float(np.median(heights)), "p10": float(np.percentile(heights, 10)),
                                  "p90": float(np.percentile(heights, 90)), "pairs": len(heights)},
        "lidar_plane_height_m": {"median": float(np.median(lidar_h)), "p10": float(np.percentile(lidar_h, 10)),
                                 "p90": float(np.percentile(lidar_h, 90)), "frames": len(lidar_h)},
        "gt_step_m_median": float(np.median([r["gt_step_m"] for r in res["pairs"]])),
    }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/gfm-pose-benchmark"))
    ap.add_argument("--out", type=Path, default=RESULTS / "poses.json")
    ap.add_argument("--skip-kitti", action="store_true")
    ap.add_argument("--smooth-speeds", action="store_true", help="PoseEstimationConfig.smooth_speeds (off by default)")
    args = ap.parse_args(argv)
    cfg = PoseEstimationConfig(smooth_speeds=args.smooth_speeds)
    t_start = time.perf_counter()
    sets: dict[str, dict] = {}
    if not args.skip_kitti and KITTI.is_dir():
        res = kitti(cfg)
        sets["kitti-odometry-04"] = {"aggregate": aggregate([res]), "runs": [res]}
        print(f"kitti done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    for dom in DOMAINS:
        runs = []
        for seed in args.seeds:
            clip = synthetic_clip(args.cache, dom, args.frames, seed, args.width, args.height)
            normals = [clip.load_ground_truth(i).normal for i in range(len(clip))]
            res = evaluate_clip(clip, normals, cfg)
            res["seed"] = seed
            runs.append(res)
        sets[dom] = {"aggregate": aggregate(runs), "runs": runs}
        print(f"{dom} done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    out = {"config": dataclasses.asdict(cfg), "frames": args.frames, "seeds": args.seeds, "size": [args.width, args.height],
           "sets": sets, "total_seconds": time.perf_counter() - t_start}
    write_json(args.out, out)

    def f(s: dict, key: str, fmt: str) -> str:
        a = s[key]
        return "n/a" if a["median"] is None else f"{a['median']:{fmt}} / {a['p90']:{fmt}}"

    print("| set | pairs ok | dropped (reasons) | rot deg med/p90 | t-dir deg med/p90 | scale err med/p90 "
          "| normal deg med/p90 | chained step err med/p90 | s/pair |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, s in sets.items():
        a = s["aggregate"]
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(a["dropped_reasons"].items())) or "-"
        print(f"| {name} | {a['pairs_ok']}/{a['pairs']} | {reasons} | {f(a, 'rotation_deg', '.3f')} "
              f"| {f(a, 'translation_dir_deg', '.2f')} | {f(a, 'scale_error', '.3f')} | {f(a, 'normal_deg', '.2f')} "
              f"| {f(a, 'step_error', '.3f')} | {a['seconds_per_pair']:.2f} |")
    if "kitti-odometry-04" in sets:
        san = sets["kitti-odometry-04"]["runs"][0]["sanity"]
        g, li = san["gt_pose_road_height_m"], san["lidar_plane_height_m"]
        print(f"\nKITTI 04 sanity: stated camera height {san['stated_camera_height_m']} m; road plane triangulated with "
              f"the GT poses: median {g['median']:.3f} m (p10 {g['p10']:.3f}, p90 {g['p90']:.3f}, {g['pairs']} pairs); "
              f"LiDAR RANSAC plane: median {li['median']:.3f} m (p10 {li['p10']:.3f}, p90 {li['p90']:.3f}); "
              f"GT step median {san['gt_step_m_median']:.3f} m/frame.")
    print(f"\ntotal {out['total_seconds']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
