"""Base weights side by side: every synthetic domain (training and held-out) and real KITTI.

    python benchmarks/base_model_comparison.py runs/base/gfm-lite-mono-8m.safetensors \
        runs/base/gfm-effnet-lite0.safetensors runs/base/depth-lite-mono-8m.safetensors

Evaluation clips use world seed 999 (``--world-seed``), which base training never renders (it
uses seeds 1000+), so even the training domains are scored on unseen roads; a second seed
below 1000 that adaptation does not use either (998) is an independent draw to confirm a
choice made on 999. KITTI: frames 41-50
against LiDAR (Eigen crop, 80 m cap, gamma from RANSAC on the LiDAR points).
Writes benchmarks/results/base_models.json.

Models of different input sizes (320x96 against 640x192) are compared on the same ground
truth with ``--eval-size 640x192``: each model runs at its own input size and its maps are
brought to the ground truth's resolution (``adaptation.evaluation``).

    python benchmarks/base_model_comparison.py models/weights/gfm-effnet-lite0.safetensors \
        runs/base640/gfm-effnet-lite0-640x192.safetensors --eval-size 640x192 \
        --out benchmarks/results/resolution.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from benchmarks_common import KITTI, RESULTS, summarise, synthetic_clip, write_json

from adaptation.data.clips import read_clip
from adaptation.evaluation.evaluate import EvalConfig, evaluate_model
from adaptation.synthetic.domains import DOMAINS, HELD_OUT_DOMAINS
from models.checkpoint import load_checkpoint



def _size(text: str) -> tuple[int, int]:
    width, _, height = text.partition("x")
    return int(width), int(height)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", type=Path, nargs="+")
    p.add_argument("--eval-frames", type=int, default=6)
    p.add_argument("--world-seed", type=int, default=999, help="world seed of the synthetic evaluation clips")
    p.add_argument("--data", type=Path, default=Path("runs/bench-data"))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--eval-size", type=_size, default=None, metavar="WxH",
                   help="render the synthetic ground truth at this size for every model (default: each model's own)")
    p.add_argument("--out", type=Path, default=RESULTS / "base_models.json")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    results: dict[str, object] = {"held_out_domains": list(HELD_OUT_DOMAINS), "world_seed": args.world_seed,
                                  "eval_frames": args.eval_frames, "models": {}}
    for ckpt in args.checkpoints:
        loaded = load_checkpoint(ckpt)
        size = args.eval_size or (loaded.config.width, loaded.config.height)
        entry: dict[str, object] = {"provenance": loaded.meta.provenance, "input_size": [loaded.config.width, loaded.config.height],
                                    "eval_size": list(size), "synthetic": {}}
        for domain in DOMAINS:
            clip = synthetic_clip(args.data, domain, args.eval_frames, args.world_seed, *size)
            entry["synthetic"][domain] = summarise(evaluate_model(loaded.model, [clip], EvalConfig()))
        if KITTI.exists():
            kitti = read_clip(KITTI).frames(41, 51)
            entry["kitti"] = summarise(evaluate_model(loaded.model, [kitti], EvalConfig(eigen_crop=True)))
        results["models"][ckpt.stem] = entry
        write_json(args.out, results)
        print(ckpt.stem, json.dumps({d: v["le80m"]["gamma_abs_diff"] for d, v in entry["synthetic"].items()}))


if __name__ == "__main__":
    main()
