"""models.static_mask: polygons in fractions of the image, rasterised at any size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.checks import GeometryInputError
from models.static_mask import MAX_POLYGONS, MAX_VERTICES, StaticMask

BONNET = [[[0.0, 0.8], [1.0, 0.8], [1.0, 1.0], [0.0, 1.0]]]


@pytest.mark.parametrize(("height", "width"), [(10, 20), (192, 640), (375, 1242)])
def test_a_bottom_band_masks_the_rows_whose_centres_lie_in_it(height: int, width: int) -> None:
    mask = StaticMask.from_lists(BONNET).mask(height, width)
    rows = (np.arange(height) + 0.5) / height >= 0.8  # row centres as fractions of the height
    assert mask.shape == (height, width) and mask.dtype == bool
    np.testing.assert_array_equal(mask, np.repeat(rows[:, None], width, axis=1))


def test_a_triangle_covers_half_the_image_at_every_size() -> None:
    triangle = StaticMask.from_lists([[[0, 0], [1, 0], [0, 1]]])
    for height, width in ((100, 100), (192, 640), (375, 1242)):
        share = triangle.mask(height, width).mean()
        assert share == pytest.approx(0.5, abs=2.0 / min(height, width))  # the diagonal's pixels


def test_polygons_add_up() -> None:
    two = StaticMask.from_lists([[[0, 0], [0.25, 0], [0.25, 1], [0, 1]], [[0.75, 0], [1, 0], [1, 1], [0.75, 1]]])
    mask = two.mask(4, 8)
    assert mask.sum(axis=1).tolist() == [4, 4, 4, 4]  # columns 0-1 and 6-7


def test_most_of_the_image_may_be_masked_but_not_nearly_all() -> None:
    assert StaticMask.from_lists([[[0, 0.15], [1, 0.15], [1, 1], [0, 1]]]).mask(100, 100).mean() == pytest.approx(0.85)


def _inside_by_ray_casting(polygons: list[np.ndarray], x: float, y: float) -> bool:
    """Even-odd rule for one point: crossings of its row (half-open in y) right of it, any polygon odd."""
    for pts in polygons:
        odd = False
        for (x0, y0), (x1, y1) in zip(pts, np.roll(pts, -1, axis=0)):
            if min(y0, y1) <= y < max(y0, y1) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                odd = not odd
        if odd:
            return True
    return False


@pytest.mark.parametrize("seed", range(6))
def test_the_raster_is_the_even_odd_rule_at_every_pixel_centre(seed: int) -> None:
    """Overlapping, self-intersecting and grid-aligned polygons (shared rows and vertices) against
    the rule evaluated pixel by pixel."""
    rng = np.random.default_rng(seed)
    polygons = [rng.random((int(rng.integers(3, 12)), 2)) for _ in range(int(rng.integers(1, MAX_POLYGONS + 1)))]
    if seed % 2:
        polygons = [np.round(p * 6) / 6 for p in polygons]  # vertices on pixel rows and columns
    try:
        mask = StaticMask.from_lists([p.tolist() for p in polygons])
    except GeometryInputError:
        pytest.skip("this draw covers more than the limit")
    height, width = 17, 29
    expected = [[_inside_by_ray_casting(polygons, (c + 0.5) / width, (r + 0.5) / height) for c in range(width)]
                for r in range(height)]
    np.testing.assert_array_equal(mask.mask(height, width), np.array(expected))


def test_the_json_form_round_trips() -> None:
    mask = StaticMask.from_lists(BONNET)
    assert StaticMask.from_lists(mask.to_lists()) == mask
    assert mask.to_lists() == BONNET


@pytest.mark.parametrize(("polygons", "names"), [
    ([], "1 to 16 polygons"),
    ([[[0, 0], [1, 0]]], "static_mask[0]: a polygon needs 3"),
    ([[[0, 0], [1, 0], [1, 1.5]]], "static_mask[0][2]"),
    ([[[0, 0], [1, 0], [-0.1, 1]]], "static_mask[0][2]"),
    ([[[0, 0], [1, 0], [math.nan, 1]]], "static_mask[0][2]"),
    ([[[0, 0], [1, 0], [1, 1, 1]]], "static_mask[0][2]"),
    ([[[0, 0], [1, 0], [1, 1]]] * (MAX_POLYGONS + 1), "1 to 16 polygons"),
    ([[[0, 0]] * (MAX_VERTICES + 1)], "3 to 64 vertices"),
    ([[["a", 0], [1, 0], [1, 1]]], "expected [[[x, y], ...], ...] of numbers"),
    (3, "expected [[[x, y], ...], ...] of numbers"),
    ([[[0, 0], [1, 0], [1, 1], [0, 1]]], "covers 100% of the image; at most 90%"),
    ([[[0, 0.05], [1, 0.05], [1, 1], [0, 1]]], "covers 95% of the image"),
])
def test_a_malformed_mask_is_refused_naming_the_problem(polygons: object, names: str) -> None:
    with pytest.raises(GeometryInputError, match=names.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        StaticMask.from_lists(polygons)  # type: ignore[arg-type]


def test_a_mask_needs_a_positive_size() -> None:
    with pytest.raises(GeometryInputError, match="height/width"):
        StaticMask.from_lists(BONNET).mask(0, 4)
