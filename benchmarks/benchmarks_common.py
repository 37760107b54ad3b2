"""What the benchmark scripts share: paths, clip rendering, headline summaries, JSON output."""

from __future__ import annotations

import json
import os
from pathlib import Path

from adaptation.data.clips import Clip, read_clip
from adaptation.evaluation.evaluate import EvaluationReport
from adaptation.synthetic.domains import cached_domain_clip

RESULTS = Path(__file__).resolve().parent / "results"
KITTI = Path(os.environ.get("GFM_KITTI_DIR")
             or Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti-odometry-04")
"""KITTI odometry 04 (its calib.txt, poses, LiDAR depth): ``GFM_KITTI_DIR``, else ``../shared/data``
beside the clone, where this project keeps it."""


def synthetic_clip(root: Path, domain: str, frames: int, seed: int, width: int, height: int) -> Clip:
    """A rendered clip with its mounting metadata (reference normal), cached by domain, seed, size
    and the code that rendered it (``domain`` may name a speed,
    :func:`adaptation.synthetic.domains.get_domain`; a render by older code is made again:
    :func:`adaptation.synthetic.domains.cached_domain_clip`)."""
    return read_clip(cached_domain_clip(root / f"{domain}-seed{seed}-{width}x{height}-{frames}f", domain, frames,
                                        seed, width, height))


def overrides(items: list[str]) -> dict[str, float]:
    """``["w_plane=10", ...]`` -> ``{"w_plane": 10.0}`` (numeric fields only)."""
    return {k: float(v) for k, v in (item.split("=", 1) for item in items)}


def summarise(report: EvaluationReport) -> dict[str, object]:
    """The headline figures: overall (80 m cap) and <= 20 m, metric depth and gamma."""
    out: dict[str, object] = {"frames": report.frames, "gt_gamma": report.gt_gamma,
                              "normal_error_deg": report.normal_error_deg,
                              "frame_normal_errors_deg": list(report.frame_normal_errors_deg)}
    for b in report.bins:
        if b.max_depth in (20.0, 80.0):
            out[f"le{int(b.max_depth)}m"] = {
                "gamma_abs_diff": b.gamma.abs_diff, "gamma_rmse": b.gamma.rmse, "gamma_delta1": b.gamma.a1,
                "depth_abs_rel": b.depth.abs_rel, "depth_rmse": b.depth.rmse, "depth_delta1": b.depth.a1,
                "depth_abs_rel_median_scaled": b.depth_median_scaled.abs_rel,
            }
    return out


def write_json(path: Path, data: dict[str, object]) -> None:
    """Atomic write, so a report reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float))
    os.replace(tmp, path)
