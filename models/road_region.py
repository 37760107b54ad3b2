"""Where the road is expected in an image: a centred lower trapezoid, and the regions the code uses.

One definition (:class:`RoadRegion`) for every place that looks for the road by position
alone; the named regions differ on purpose, each for the reason its docstring gives.

Convention: pixel centres at integer coordinates (row ``v`` grows downwards), the region is
centred at ``u = W / 2``; fractions of the image's own height and width, so a region is the
same at every input size.

Example:
    >>> PAPER_ROAD_REGION.mask(4, 4).astype(int).tolist()
    [[0, 0, 0, 0], [0, 0, 0, 0], [0, 1, 1, 0], [1, 1, 1, 1]]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.checks import GeometryInputError

__all__ = ["GATE_ROAD_REGION", "LANE_ROAD_REGION", "PAPER_ROAD_REGION", "PRIOR_ROAD_REGION", "RoadRegion"]


@dataclass(frozen=True)
class RoadRegion:
    """A lower trapezoid: its top edge at row ``top * H``, ``top_width * W`` wide, widening
    linearly to ``bottom_width * W`` at the bottom row.

    Attributes:
        top: row of the top edge as a fraction of H, in ``[0, 1)``.
        top_width: width of the top edge as a fraction of W, in ``(0, 1]``.
        bottom_width: width of the bottom edge as a fraction of W, in ``(0, 1]``.
    """

    top: float
    top_width: float
    bottom_width: float

    def __post_init__(self) -> None:
        if not (0 <= self.top < 1 and 0 < self.top_width <= 1 and 0 < self.bottom_width <= 1):
            raise GeometryInputError(f"RoadRegion: top/top_width/bottom_width expected in [0,1), (0,1], (0,1], "
                                     f"got {self.top}, {self.top_width}, {self.bottom_width}")

    def mask(self, height: int, width: int) -> np.ndarray:
        """``(H, W)`` bool mask of the region in an image of ``height`` x ``width`` pixels."""
        if height <= 0 or width <= 0:
            raise GeometryInputError(f"height/width: must be > 0, got {height}x{width}")
        v = np.arange(height, dtype=np.float64)[:, None] + 0.5  # row centres, H x 1
        u = np.arange(width, dtype=np.float64)[None, :] + 0.5  # 1 x W
        v0 = self.top * height
        frac = np.clip((v - v0) / max(height - 0.5 - v0, 1e-9), 0.0, 1.0)  # 1 at the bottom row
        half = 0.5 * width * (self.top_width + (self.bottom_width - self.top_width) * frac)
        return (v >= v0) & (np.abs(u - 0.5 * width) <= half)


PAPER_ROAD_REGION = RoadRegion(top=0.55, top_width=0.4, bottom_width=1.0)
"""The paper's ground-truth trapezoid: the RANSAC road plane of GT gamma and of the depth-only
baselines is fitted in it, and pose estimation looks for road corners and aligns the road in it."""

PRIOR_ROAD_REGION = RoadRegion(top=0.5, top_width=0.4, bottom_width=1.0)
"""Support of the road mask's spatial prior (the training loss): the lower half, a little above
the paper's trapezoid, because the Gaussian prior, not the edge, does the weighting there."""

GATE_ROAD_REGION = RoadRegion(top=0.6, top_width=0.3, bottom_width=0.7)
"""The gate's road geometry: rows from 0.6 H down, 0.3 W wide at the top widening to 0.7 W.
Within ~20 m on a level KITTI-like camera, a few metres ahead on a 12-degree-pitched one;
narrower than the paper's trapezoid to keep most curbs, sidewalks and parked cars out of a
check that must not fail a good candidate."""

LANE_ROAD_REGION = RoadRegion(top=0.55, top_width=0.3, bottom_width=0.6)
"""Where pose estimation fits the road plane first: the paper's trapezoid without its verges
(0.3 W wide at the top, 0.6 W at the bottom), because the bottom corners hold curbs, sidewalks,
grass and parked cars a few centimetres to decimetres off the road, which pull the plane, and so
the metric scale, with them. On KITTI 04 with the true poses, keeping only what its LiDAR puts
within 10 cm of the road moves the plane's mean speed ratio 0.985 -> 0.995. Chosen of three
widths (bottom 1.0, 0.6, 0.5) on KITTI 04 and the nine synthetic rigs
(``benchmarks/pose_plane_region.py``, docs/BENCHMARKS_FINDINGS.md): the narrowest is better on
KITTI and most rigs and worse on the queue, whose lead vehicle fills the lane."""
