"""A camera's reference triplets: held-out triplets of earlier jobs, kept across jobs for the gate."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from adaptation.batch import TripletBatch
from models.checks import GeometryInputError

__all__ = ["reference_batch", "spread_evenly"]


def spread_evenly(counts: Sequence[int], max_items: int) -> list[tuple[int, int]]:
    """``(job, index)`` pairs of at most ``max_items`` items taken round robin over jobs holding
    ``counts`` items (the first of each job, then the second, ...), sorted by job then index.

    >>> spread_evenly([5, 2, 1], 6)
    [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (2, 0)]
    """
    order = [(j, i) for i in range(max(counts, default=0)) for j, n in enumerate(counts) if i < n]
    return sorted(order[:max_items])


def reference_batch(batches: Sequence[TripletBatch], max_triplets: int = 8) -> TripletBatch | None:
    """At most ``max_triplets`` triplets spread evenly over ``batches`` (oldest first), as one batch.

    Each batch is the held-out split of one job that production was adapted on; every batch
    contributes about the same number of triplets (the first of each, then the second, ...),
    so the reference keeps the oldest road as well as the newest, as a replay memory would.

    Args:
        batches: held-out batches of one camera, each ``B_i`` triplets at one frame size
            ``H x W``, with poses (the gate scores with fixed poses).
        max_triplets: the reference's size (the gate's cost: two forwards per triplet).

    Returns:
        ``(min(max_triplets, sum B_i), ...)`` triplets, or None when ``batches`` is empty.

    Raises:
        GeometryInputError: if a batch has no poses or the frame sizes differ.
    """
    if max_triplets < 1:
        raise ValueError(f"max_triplets must be >= 1, got {max_triplets}")
    if not batches:
        return None
    sizes = {tuple(b.frames.shape[-2:]) for b in batches}
    if len(sizes) != 1:
        raise GeometryInputError(f"reference batches: frame sizes differ {sorted(sizes)}")
    if any(b.poses is None for b in batches):
        raise GeometryInputError("reference batches: every batch needs poses (the gate scores with fixed poses)")
    order = spread_evenly([int(b.frames.shape[0]) for b in batches], max_triplets)

    def cat(field: str) -> torch.Tensor:
        return torch.cat([getattr(batches[j], field)[i:i + 1] for j, i in order])

    def static_mask(b: TripletBatch) -> torch.Tensor:  # a batch without one: all scene
        return b.static_mask if b.static_mask is not None else torch.zeros_like(b.frames[:, 0, :1], dtype=torch.bool)

    masked = any(b.static_mask is not None for b in batches)
    return TripletBatch(frames=cat("frames"), K=cat("K"), camera_height=cat("camera_height"),
                        normal_ref=cat("normal_ref"), poses=cat("poses"),
                        static_mask=torch.cat([static_mask(batches[j])[i:i + 1] for j, i in order]) if masked else None)
