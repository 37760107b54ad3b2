"""Average the weights of checkpoints of one architecture and write the mean as an fp16
checkpoint: a uniform "model soup" of fine-tunes from one start, or with ``--weights`` a
weight-space interpolation between a start and its fine-tune (WiSE-FT; both Wortsman et al.
2022).

    python scripts/average_checkpoints.py runs/base21/ft-app-s0.safetensors runs/base21/ft-app-s1.safetensors \
        runs/base21/ft-app-s2.safetensors --out runs/base21/soup.safetensors
    python scripts/average_checkpoints.py models/weights/gfm-effnet-lite0-synthetic.safetensors \
        runs/s2r/real002-fbn.safetensors --weights 0.5 0.5 --out runs/wise/a050.safetensors

Runs of one recipe that differ only in their seed land in one basin when they start from the
same weights, so their mean is a network too, and one with less of each run's noise; a
fine-tune and its start are in one basin too, and the points between them trade what the
fine-tune gained against what it moved elsewhere. Every floating tensor (weights and
BatchNorm statistics) is averaged; integer buffers (BatchNorm's batch counters) are taken
from the first checkpoint. The checkpoints must share their architecture and config.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from models.checkpoint import average_state_dicts, load_checkpoint, save_checkpoint


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", type=Path, nargs="+")
    p.add_argument("--weights", type=float, nargs="+", default=None,
                   help="one mixing weight per checkpoint, summing to 1 (default: uniform)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    if len(args.checkpoints) < 2:
        p.error("average at least two checkpoints")
    loaded = [load_checkpoint(c) for c in args.checkpoints]
    if any(c.config != loaded[0].config for c in loaded[1:]):
        p.error("the checkpoints' configs differ")
    try:
        state = average_state_dicts([c.model.state_dict() for c in loaded], args.weights)
    except ValueError as e:
        p.error(str(e))
    model = loaded[0].model
    model.load_state_dict(state)
    # The last checkpoint's provenance leads: for an interpolation it is the fine-tune's recipe.
    provenance = {**loaded[-1].meta.provenance, "averaged_from": ",".join(c.name for c in args.checkpoints),
                  "averaging_weights": "uniform" if args.weights is None else ",".join(f"{w:g}" for w in args.weights),
                  "seed": ",".join(c.meta.provenance.get("seed", "?") for c in loaded)}
    save_checkpoint(args.out, model, provenance, dtype=torch.float16)
    print(f"wrote {args.out}: mean of {len(loaded)} checkpoints, weights {provenance['averaging_weights']}")


if __name__ == "__main__":
    main()
