"""The section "Pose estimation" (``poses.json``, ``pose_benchmark.py``): errors per set and the
camera-height sanity check."""

from __future__ import annotations

import math
import statistics
from typing import Any

from .numbers import num, number, pm
from .results import KITTI_NOTE


def _seed_median(run: dict[str, Any], key: str) -> float:
    """One run's median of ``key`` over its ok pairs that have it (NaN where none has)."""
    values = [num(r.get(key)) for r in run.get("pairs") or [] if r.get("ok") and r.get(key) is not None]
    return statistics.median(values) if values else math.nan


def _over_seeds(runs: list[dict[str, Any]]) -> str:
    """The runs' (world seeds') median scale error and road-normal error, mean ± sd ('-' for one run)."""
    if len(runs) < 2:
        return "-"
    return (f"{pm([_seed_median(r, 'scale_error') for r in runs], 3)} / "
            f"{pm([_seed_median(r, 'normal_deg') for r in runs], 2)}")


def poses_section(poses: dict) -> list[str]:
    size = poses.get("size") or ["?", "?"]
    out = ["## Pose estimation", "",
           f"`python benchmarks/pose_benchmark.py` (`adaptation.pose_estimation`, {size[0]}x{size[1]}, "
           f"{poses.get('frames')} frames per synthetic clip, seeds {', '.join(map(str, poses.get('seeds') or []))}; "
           "KITTI 04: all its frames). "
           "Errors are median (p90) over the pairs that pass the quality test. Road normal: against the "
           "synthetic world's exact normal, on KITTI against a RANSAC plane fitted to the frame's LiDAR road "
           "points. Step error: the chained trajectory's relative step-length error over all pairs. The pairs "
           "of a set's world seeds are pooled; the last column is each seed's own median scale error and "
           "road-normal error, mean ± sample sd over the seeds. "
           + KITTI_NOTE, "",
           "| set | pairs ok / all | dropped (reason) | rotation (deg) | translation direction (deg) | "
           "scale error | road normal (deg) | step error | s per pair | per seed: scale error / road normal |",
           "|---" * 10 + "|"]

    def mp(d: dict | None, digits: int) -> str:
        d = d or {}
        return f"{number(num(d.get('median')), digits)} ({number(num(d.get('p90')), digits)})"

    for name, s in poses.get("sets", {}).items():
        a = s.get("aggregate", {})
        why = ", ".join(f"{k} {v}" for k, v in sorted((a.get("dropped_reasons") or {}).items())) or "-"
        out.append(f"| {name} | {a.get('pairs_ok')} / {a.get('pairs')} | {why} | {mp(a.get('rotation_deg'), 3)} | "
                   f"{mp(a.get('translation_dir_deg'), 2)} | {mp(a.get('scale_error'), 3)} | "
                   f"{mp(a.get('normal_deg'), 2)} | {mp(a.get('step_error'), 3)} | "
                   f"{number(num(a.get('seconds_per_pair')), 2)} | {_over_seeds(s.get('runs') or [])} |")
    out.append("")
    for name, s in poses.get("sets", {}).items():
        for run in s.get("runs") or []:
            sanity = run.get("sanity")
            if not sanity:
                continue
            gtp, lid = sanity.get("gt_pose_road_height_m") or {}, sanity.get("lidar_plane_height_m") or {}
            out += [f"Sanity ({name}): stated camera height {number(num(sanity.get('stated_camera_height_m')), 2)} m; "
                    f"the road plane that the ground-truth poses imply sits at {number(num(gtp.get('median')), 3)} m "
                    f"(p10-p90 {number(num(gtp.get('p10')), 2)}-{number(num(gtp.get('p90')), 2)}), the LiDAR road "
                    f"plane at {number(num(lid.get('median')), 3)} m (p10-p90 {number(num(lid.get('p10')), 2)}-"
                    f"{number(num(lid.get('p90')), 2)}).", ""]
    return out
