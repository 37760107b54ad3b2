"""Where a camera sees no scene: its own bonnet, a logo, a wiper rest, a windscreen mount.

Such pixels keep their place in every frame of one camera, so they are a property of the camera
(``PUT /v1/cameras/{id}`` ``static_mask``, ``gfm adapt --static-mask``), not of a frame. Pose
estimation tracks no corner and fits no road in them, the losses and the gate leave them out.

Convention: polygons with vertices ``(x, y)`` as fractions of the image's width and height
(``(0, 0)`` the top-left corner of the image, ``(1, 1)`` the bottom-right), so one mask is the
same at every input size; a pixel is masked when its centre lies inside a polygon.

Example:
    >>> bonnet = StaticMask.from_lists([[[0, 0.75], [1, 0.75], [1, 1], [0, 1]]])
    >>> bonnet.mask(4, 2).astype(int).tolist()
    [[0, 0], [0, 0], [0, 0], [1, 1]]
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from models.checks import GeometryInputError

__all__ = ["MAX_COVERAGE", "MAX_POLYGONS", "MAX_VERTICES", "StaticMask"]

MAX_POLYGONS = 16
"""At most this many polygons per camera."""

MAX_VERTICES = 64
"""At most this many vertices per polygon."""

MAX_COVERAGE = 0.9
"""At most this share of the image may be masked: a camera that sees less scene has no road to
adapt on, and its clips would be refused as static, naming the symptom instead of the mask."""

_COVERAGE_SIZE = 128  # the share is measured on a 128 x 128 raster (fractions: any size would do)

@dataclass(frozen=True)
class StaticMask:
    """Image regions that show no scene, as polygons (see the module's convention).

    Attributes:
        polygons: 1 to :data:`MAX_POLYGONS` polygons of 3 to :data:`MAX_VERTICES` vertices
            ``(x, y)``, each coordinate a finite fraction in ``[0, 1]``, covering at most
            :data:`MAX_COVERAGE` of the image.

    Raises:
        GeometryInputError: naming the first polygon or vertex that breaks those bounds, or the
            share masked.
    """

    polygons: tuple[tuple[tuple[float, float], ...], ...]

    def __post_init__(self) -> None:
        self._check_polygons()
        share = float(_rasterise(self.polygons, _COVERAGE_SIZE, _COVERAGE_SIZE).mean())
        if share > MAX_COVERAGE:
            raise GeometryInputError(f"static_mask: covers {share:.0%} of the image; at most {MAX_COVERAGE:.0%} may "
                                     "be masked (the camera must see the road)")

    def _check_polygons(self) -> None:
        if not 1 <= len(self.polygons) <= MAX_POLYGONS:
            raise GeometryInputError(f"static_mask: 1 to {MAX_POLYGONS} polygons expected, got {len(self.polygons)}")
        for i, polygon in enumerate(self.polygons):
            if not 3 <= len(polygon) <= MAX_VERTICES:
                raise GeometryInputError(
                    f"static_mask[{i}]: a polygon needs 3 to {MAX_VERTICES} vertices, got {len(polygon)}")
            for j, vertex in enumerate(polygon):
                if len(vertex) != 2 or not all(isinstance(c, float) and math.isfinite(c) and 0 <= c <= 1 for c in vertex):
                    raise GeometryInputError(
                        f"static_mask[{i}][{j}]: a vertex is [x, y], fractions of the image in [0, 1], got {list(vertex)}")

    @classmethod
    def from_lists(cls, polygons: Sequence[Sequence[Sequence[float]]]) -> StaticMask:
        """From JSON-like nested lists ``[[[x, y], ...], ...]``.

        Raises:
            GeometryInputError: not nested lists of numbers, or out of bounds.
        """
        try:
            converted = tuple(tuple(tuple(float(c) for c in vertex) for vertex in polygon) for polygon in polygons)
        except (TypeError, ValueError) as e:
            raise GeometryInputError(f"static_mask: expected [[[x, y], ...], ...] of numbers ({e})") from None
        return cls(converted)

    def to_lists(self) -> list[list[list[float]]]:
        """The JSON form :meth:`from_lists` reads."""
        return [[list(vertex) for vertex in polygon] for polygon in self.polygons]

    def mask(self, height: int, width: int) -> np.ndarray:
        """``(H, W)`` bool, True where the image shows no scene, in an image of ``height`` x ``width`` px."""
        if height <= 0 or width <= 0:
            raise GeometryInputError(f"height/width: must be > 0, got {height}x{width}")
        return _rasterise(self.polygons, height, width).copy()


@functools.lru_cache(maxsize=32)  # a training run asks for the same size every step
def _rasterise(polygons: tuple[tuple[tuple[float, float], ...], ...], height: int, width: int) -> np.ndarray:
    """Pixel centres inside any polygon, by the even-odd rule (a crossing counted on half-open rows).

    An edge toggles the pixels of a row left of where it crosses the row, so a pixel is inside a
    polygon when an odd number of that polygon's crossings of its row lie right of its centre.
    Each crossing flips its polygon's bit (one bit per polygon, :data:`MAX_POLYGONS` <= 32) at
    the first pixel it leaves untoggled (``searchsorted``: the float comparison
    ``u < crossing``); an exclusive-or accumulated from the right then holds every pixel's
    parities: O(edges x rows + pixels), not O(edges x pixels).
    """
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    rows_of: list[np.ndarray] = []
    columns_of: list[np.ndarray] = []
    bits_of: list[np.ndarray] = []
    for bit, polygon in enumerate(polygons):
        pts = np.asarray(polygon, dtype=np.float64)
        for (x0, y0), (x1, y1) in zip(pts, np.roll(pts, -1, axis=0)):
            if y0 == y1:
                continue
            rows = np.flatnonzero((v >= min(y0, y1)) & (v < max(y0, y1)))
            crossing = x0 + (v[rows] - y0) * (x1 - x0) / (y1 - y0)  # where the edge meets each row
            rows_of.append(rows)
            columns_of.append(np.searchsorted(u, crossing, side="left"))  # pixels toggled: u < crossing
            bits_of.append(np.full(rows.size, 1 << bit, np.uint32))
    flips = np.zeros((height, width + 1), np.uint32)  # flips[r, k]: a crossing toggling k pixels of row r
    if rows_of:
        np.bitwise_xor.at(flips, (np.concatenate(rows_of), np.concatenate(columns_of)), np.concatenate(bits_of))
    parities = np.bitwise_xor.accumulate(flips[:, :0:-1], axis=1)[:, ::-1]  # the crossings right of each pixel
    return parities != 0
