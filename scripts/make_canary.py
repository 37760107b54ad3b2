"""Render the gate's canary: a few synthetic frames with exact ground truth, shipped in the package.

The canary (``adaptation/canary/canary.npz``) guards the acceptance gate
(``adaptation/gate/``) against forgetting and collapse: a candidate whose gamma or depth
error on these frames rises past a margin over its parent's is rejected. The frames come
from the four domains the shipped base weights were trained on (``docs/MODEL_CARD.md``:
``kitti-like``, ``urban-curbs``, ``suburban-slopes``, ``rural-rough-pitched``), from world
seeds the base never saw (base training used seeds 1000+, its evaluation seed 999), so a
candidate adapted to a held-out camera must keep doing what the base did well.

Stored (``np.savez_compressed``; float16 / uint8 to stay well under 1.5 MB):
    image (N, H, W, 3) uint8 RGB; gamma (N, H, W) float16 on a 1/8192 grid (0 where not valid);
    depth (N, H, W) float16 z-depth in m (0 where not valid); valid (N, H, W) uint8;
    K (N, 3, 3) float64 at (W, H); camera_height (N,) float64 m; normal (N, 3) float64
    (the frame's exact road normal, camera frame, up); domain (N,) str; seed (N,) int;
    z_start (N,) float; format str.

Usage:
    python scripts/make_canary.py [--out adaptation/canary/canary.npz]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from adaptation.synthetic.domains import render_clip

FORMAT = "gfm-canary/1"
WIDTH, HEIGHT = 640, 192
# (domain, world seed, metres along the road where the one-frame clip starts)
FRAMES: tuple[tuple[str, int, float], ...] = (
    ("kitti-like", 7001, 0.0),
    ("kitti-like", 7002, 37.0),
    ("urban-curbs", 7003, 12.0),
    ("suburban-slopes", 7004, 55.0),
    ("rural-rough-pitched", 7005, 20.0),
    ("rural-rough-pitched", 7006, 71.0),
)
GAMMA_QUANTUM = 1.0 / 8192
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "adaptation" / "canary" / "canary.npz"


def render_canary() -> dict[str, np.ndarray]:
    """Render :data:`FRAMES` at ``WIDTH x HEIGHT``; returns the arrays stored in the npz."""
    frames = [render_clip(dom, 1, seed=seed, width=WIDTH, height=HEIGHT, z_start=z)[0] for dom, seed, z in FRAMES]
    valid = np.stack([f.valid for f in frames])
    gamma = np.stack([np.where(f.valid, f.gamma, 0.0) for f in frames])
    # Rounded to a 1/8192 grid (error <= 6.1e-5, far below the 0.01 gamma tolerance and the
    # base model's ~0.005 error) so the float16 mantissa noise does not cost 400 kB.
    gamma = (np.round(gamma / GAMMA_QUANTUM) * GAMMA_QUANTUM).astype(np.float16)
    depth = np.stack([np.where(f.valid, f.depth, 0.0) for f in frames]).astype(np.float16)
    return {
        "format": np.array(FORMAT),
        "image": np.stack([f.image for f in frames]).astype(np.uint8),
        "gamma": gamma,
        "depth": depth,
        "valid": valid.astype(np.uint8),
        "K": np.stack([f.K for f in frames]).astype(np.float64),
        "camera_height": np.array([f.camera_height for f in frames], dtype=np.float64),
        "normal": np.stack([f.normal for f in frames]).astype(np.float64),
        "domain": np.array([d for d, _, _ in FRAMES]),
        "seed": np.array([s for _, s, _ in FRAMES], dtype=np.int64),
        "z_start": np.array([z for _, _, z in FRAMES], dtype=np.float64),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    arrays = render_canary()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"{args.out}: {args.out.stat().st_size / 1e6:.2f} MB, {len(FRAMES)} frames at {WIDTH}x{HEIGHT}")


if __name__ == "__main__":
    main()
