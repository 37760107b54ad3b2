"""Pose estimation's limit on the road normal against the mounting normal, on KITTI 04.

    python benchmarks/pose_normal_limit.py

``PoseEstimationConfig.max_normal_angle_deg`` at 3 and 5 degrees (the gate's ``max_normal_deg``),
with the stated mounting normal right and with it pitched 4 degrees (a pitch stated slightly
wrong, or a hill): pairs that pass, and their errors against KITTI's poses and LiDAR road planes
(``benchmarks/pose_benchmark.py``'s measures). Deterministic (fixed RANSAC seeds): one run.
Writes ``benchmarks/results/pose_normal_limit.json``.
"""

import dataclasses
import math
import time

import numpy as np
from benchmarks_common import KITTI, RESULTS, write_json
from pose_benchmark import aggregate, evaluate_clip

from adaptation.data.clips import read_clip
from adaptation.pose_estimation import PoseEstimationConfig
from models.ransac import gamma_from_depth_ransac

PITCH_ERROR_DEG = 4.0


def main() -> None:
    clip = read_clip(KITTI)
    lidar = []
    for i in range(len(clip)):
        gt = clip.load_ground_truth(i)
        lidar.append(None if gt is None else gamma_from_depth_ransac(gt.depth, clip.K, seed=i).plane.normal)
    n = np.asarray(clip.normal_ref, dtype=np.float64)
    a = math.radians(PITCH_ERROR_DEG)  # the stated normal pitched about the camera x axis
    R = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    out = {}
    for tilt in (False, True):
        c = dataclasses.replace(clip, normal_ref=R @ n) if tilt else clip
        for deg in (3.0, 5.0):
            t = time.perf_counter()
            res = evaluate_clip(c, lidar, PoseEstimationConfig(max_normal_angle_deg=deg))
            agg = aggregate([res])
            out[f"off{PITCH_ERROR_DEG * tilt:g}deg-limit{deg:g}"] = {k: agg[k] for k in ("pairs", "pairs_ok", "dropped_reasons", "rotation_deg", "scale_error", "normal_deg", "step_error")}
            print(f"stated normal off by {PITCH_ERROR_DEG * tilt:g} deg, limit {deg:g}: {agg['pairs_ok']}/{agg['pairs']} pairs, "
                  f"scale error {agg['scale_error']}, rotation {agg['rotation_deg']}, normal {agg['normal_deg']} "
                  f"({time.perf_counter() - t:.0f} s)", flush=True)
    write_json(RESULTS / "pose_normal_limit.json", out)


if __name__ == "__main__":
    main()
