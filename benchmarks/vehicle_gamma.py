"""The base's gamma on vehicles: does it read the lower half of a truck as road?

    python benchmarks/vehicle_gamma.py models/weights/gfm-effnet-lite0.safetensors runs/base21/new.safetensors

Renders frames of every synthetic domain (world seed 999, never trained on) in memory, once
for all checkpoints, runs each checkpoint through the one prediction pipeline (`models.predict.predict`) at its own
input size with maps at the frame's size, and scores the pixels where the ray hits a vehicle
(`SyntheticFrame.vehicle`) within 20 m:

- ``gamma_abs_diff``: mean |gamma - gamma_gt| over those pixels (frames pooled);
- ``read_as_road``: the fraction of them whose true height is over 0.3 m that the model
  puts below 0.1 m (gamma * depth): vehicle body read as road;
- ``road_gamma_abs_diff``: the same error on the road pixels within 20 m, for contrast.

Writes benchmarks/results/vehicle_gamma.json.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from benchmarks_common import RESULTS, write_json

from adaptation.synthetic.domains import DOMAINS, HELD_OUT_DOMAINS, iter_clip
from adaptation.synthetic.render import SyntheticFrame
from models.camera import PinholeCamera
from models.checkpoint import load_checkpoint
from models.predict import predict

NEAR_M = 20.0
BODY_M = 0.3  # true height above which a vehicle pixel is body, not tyre contact
ROAD_LIKE_M = 0.1


def scored_frames(domain: str, frames: int, size: tuple[int, int], stride: int) -> list[SyntheticFrame]:
    """Every ``stride``-th frame of the domain's drive on world seed 999, rendered once for all models."""
    return [f for k, f in enumerate(iter_clip(domain, frames * stride, 999, *size)) if k % stride == 0]


def score_domain(model: torch.nn.Module, frames: list[SyntheticFrame]) -> dict[str, float]:
    errors, road_errors, body, read_as_road = [], [], 0, 0
    for frame in frames:
        h, w = frame.depth.shape
        camera = PinholeCamera(frame.K, w, h, frame.camera_height)
        pred = predict(model, frame.image, camera, output_size=(w, h))
        near = frame.valid & (frame.depth <= NEAR_M)
        vehicle = frame.vehicle & near
        errors.append(np.abs(pred.gamma[vehicle] - frame.gamma[vehicle]))
        road_errors.append(np.abs(pred.gamma[frame.road & near] - frame.gamma[frame.road & near]))
        tall = vehicle & (frame.height > BODY_M)
        body += int(tall.sum())
        read_as_road += int((tall & (pred.gamma * frame.depth < ROAD_LIKE_M)).sum())
    err = np.concatenate(errors)
    return {"vehicle_pixels": int(err.size),
            "gamma_abs_diff": float(err.mean()) if err.size else float("nan"),
            "read_as_road": read_as_road / body if body else float("nan"),
            "road_gamma_abs_diff": float(np.concatenate(road_errors).mean())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", type=Path, nargs="+")
    p.add_argument("--frames", type=int, default=8, help="frames scored per domain")
    p.add_argument("--stride", type=int, default=5, help="frames apart (the drive between scored frames)")
    p.add_argument("--size", default="640x192", help="render size WxH")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=RESULTS / "vehicle_gamma.json")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    width, _, height = args.size.partition("x")
    size = (int(width), int(height))
    results: dict[str, object] = {"held_out_domains": list(HELD_OUT_DOMAINS), "near_m": NEAR_M, "frames": args.frames,
                                  "stride": args.stride, "size": list(size), "world_seed": 999, "models": {}}
    frames = {d: scored_frames(d, args.frames, size, args.stride) for d in DOMAINS}
    for ckpt in args.checkpoints:
        model = load_checkpoint(ckpt).model
        scores = {d: score_domain(model, frames[d]) for d in DOMAINS}
        results["models"][ckpt.stem] = scores
        write_json(args.out, results)
        for d, s in scores.items():
            print(f"{ckpt.stem:32s} {d:22s} vehicle {s['gamma_abs_diff']:.4f} read-as-road {s['read_as_road']:.3f} "
                  f"road {s['road_gamma_abs_diff']:.4f} ({s['vehicle_pixels']} px)")


if __name__ == "__main__":
    main()
