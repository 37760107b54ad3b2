"""The road normal's error on each evaluated KITTI frame, before and after, which the means in
the target table hide."""

from __future__ import annotations

from .numbers import mean_std, num, number
from .results import KITTI_NOTE
from .runs import MODES, Runs, first_seed


def kitti_normals_section(runs: Runs) -> list[str]:
    picks = [(mode, first_seed(runs.get(("gfm", "kitti", mode), {}))) for mode in MODES]
    picks = [(m, p) for m, p in picks if p is not None]
    if not picks:
        return []
    before = picks[0][1][1]["before"].get("frame_normal_errors_deg") or []
    frames = int(num(picks[0][1][1]["before"].get("frames")) or 0)
    cols = [("before (parent)", before)] + [(f"{m} (seed {s}), after", r["after"].get("frame_normal_errors_deg") or [])
                                            for m, (s, r) in picks]
    n = max(len(c) for _, c in cols)
    label = (lambda i: f"{41 + i:06d}") if n == frames == 10 else (lambda i: f"#{i + 1}")
    out = ["### KITTI: road normal per evaluated frame", "",
           "Angle (deg) between the predicted road normal and the normal of the RANSAC plane fitted to the "
           "frame's LiDAR road points, frames 41-50 of odometry 04. " + KITTI_NOTE, "",
           "| frame | " + " | ".join(c for c, _ in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for i in range(n):
        out.append(f"| {label(i)} | " + " | ".join(number(num(c[i]), 2) if i < len(c) else "n/a" for _, c in cols) + " |")
    out.append("| mean | " + " | ".join(number(mean_std([num(x) for x in c])[0], 2) for _, c in cols) + " |")
    return out + [""]
