"""The photometric score of two networks on one common mask."""

from __future__ import annotations

import math

import torch

from adaptation.losses import PathError, masked_mean

__all__ = ["common_mask_errors", "mask_fraction"]


def mask_fraction(maps: list[PathError] | None) -> float | None:
    """Share of the pixels one network's own mask keeps (mean over scales)."""
    return None if maps is None else float(torch.stack([m.valid.float().mean() for m in maps]).mean())


def common_mask_errors(parent: list[PathError] | None, candidate: list[PathError] | None) -> tuple[float, float, float]:
    """``(e_parent, e_candidate, fraction)``: both networks' photometric error, mean over scales of
    the mean over the pixels *both* masks keep (in-image and auto-masked for each), and that
    common mask's share of the pixels. On its own mask a candidate whose warps got worse would
    keep only the pixels where it still beats the unwarped frames, and could lower its mean."""
    if parent is None or candidate is None:
        return math.nan, math.nan, 0.0
    masks = [p.valid & c.valid for p, c in zip(parent, candidate, strict=True)]
    e_par = float(torch.stack([masked_mean(p.error, m) for p, m in zip(parent, masks, strict=True)]).mean())
    e_cand = float(torch.stack([masked_mean(c.error, m) for c, m in zip(candidate, masks, strict=True)]).mean())
    fraction = float(torch.stack([m.float().mean() for m in masks]).mean())
    return (e_par, e_cand, fraction) if fraction > 0 else (math.nan, math.nan, 0.0)
