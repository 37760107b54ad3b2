"""Metrics against numbers computed by hand on 3-5 pixel arrays."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from adaptation.evaluation.metrics import (
    DepthMetrics,
    GammaMetrics,
    depth_metrics,
    eigen_crop_mask,
    gamma_metrics,
    mean_metrics,
    metrics_by_range,
)
from models.checks import GeometryInputError


class TestDepthMetrics:
    def test_hand_computed(self) -> None:
        gt = np.array([2.0, 4.0, 5.0, 10.0])
        pred = np.array([3.0, 4.0, 6.0, 18.0])  # ratios 1.5, 1, 1.2, 1.8
        m = depth_metrics(pred, gt)
        assert m.count == 4
        assert m.median_scale is None
        assert m.abs_rel == pytest.approx((0.5 + 0 + 0.2 + 0.8) / 4)
        assert m.sq_rel == pytest.approx((1 / 2 + 0 + 1 / 5 + 64 / 10) / 4)
        assert m.rmse == pytest.approx(math.sqrt((1 + 0 + 1 + 64) / 4))
        assert m.rmse_log == pytest.approx(
            math.sqrt((math.log(1.5) ** 2 + math.log(1.2) ** 2 + math.log(1.8) ** 2) / 4)
        )
        assert (m.a1, m.a2, m.a3) == (0.5, 0.75, 1.0)  # 1.25, 1.5625, 1.953125

    def test_cap_floor_and_clamp(self) -> None:
        # gt 90 (> 80 m cap), 0 (no GT) and NaN are left out; pred 100 is clamped to 80.
        gt = np.array([0.0, 90.0, np.nan, 50.0, 10.0])
        pred = np.array([5.0, 90.0, 3.0, 100.0, 0.0])
        m = depth_metrics(pred, gt)
        assert m.count == 2
        # pixel 50 -> 80: |30|/50; pixel 10 -> 1e-3: |10 - 1e-3| / 10
        assert m.abs_rel == pytest.approx((30 / 50 + (10 - 1e-3) / 10) / 2)
        assert m.rmse == pytest.approx(math.sqrt((30**2 + (10 - 1e-3) ** 2) / 2))

    def test_mask(self) -> None:
        gt = np.array([2.0, 4.0])
        m = depth_metrics(np.array([3.0, 4.0]), gt, np.array([False, True]))
        assert (m.count, m.abs_rel) == (1, 0.0)

    def test_median_scaling(self) -> None:
        gt = np.array([2.0, 4.0, 6.0])
        pred = np.array([1.0, 2.0, 4.0])  # median(gt)/median(pred) = 4/2 = 2 -> [2, 4, 8]
        m = depth_metrics(pred, gt, median_scaling=True)
        assert m.median_scale == pytest.approx(2.0)
        assert m.abs_rel == pytest.approx((0 + 0 + 2 / 6) / 3)
        metric = depth_metrics(pred, gt)
        assert metric.median_scale is None
        assert metric.abs_rel == pytest.approx((0.5 + 0.5 + 2 / 6) / 3)

    def test_empty_is_nan_and_json_safe(self) -> None:
        m = depth_metrics(np.array([1.0]), np.array([0.0]))
        assert m.count == 0 and math.isnan(m.abs_rel)
        d = m.to_dict()
        assert d["abs_rel"] is None and d["count"] == 0
        json.dumps(d, allow_nan=False)

    def test_shape_mismatch_raises(self) -> None:
        with pytest.raises(GeometryInputError, match="pred"):
            depth_metrics(np.ones(3), np.ones(4))


class TestRangeBins:
    def test_cumulative_bins(self) -> None:
        gt = np.array([10.0, 30.0, 50.0, 70.0])
        pred = np.array([11.0, 30.0, 50.0, 70.0])
        bins = metrics_by_range(pred, gt)
        assert [b.max_depth for b in bins] == [20.0, 40.0, 60.0, 80.0]
        assert [b.depth.count for b in bins] == [1, 2, 3, 4]
        assert [b.depth.abs_rel for b in bins] == pytest.approx([0.1, 0.1 / 2, 0.1 / 3, 0.1 / 4])
        assert all(b.gamma is None for b in bins)

    def test_edge_is_inclusive_and_gamma_binned_by_depth(self) -> None:
        gt = np.array([20.0, 20.5])
        g_gt = np.array([0.1, 0.2])
        g_pred = np.array([0.1, 0.0])
        bins = metrics_by_range(gt, gt, pred_gamma=g_pred, gt_gamma=g_gt, bins=(20.0, 40.0))
        assert bins[0].depth.count == 1 and bins[0].gamma.count == 1
        assert bins[0].gamma.abs_diff == 0.0
        assert bins[1].gamma.abs_diff == pytest.approx(0.1)

    def test_median_scaling_per_bin(self) -> None:
        gt = np.array([10.0, 50.0])
        pred = np.array([5.0, 100.0])
        bins = metrics_by_range(pred, gt, bins=(20.0,), median_scaling=True)
        assert bins[0].depth.median_scale == pytest.approx(2.0)
        assert bins[0].depth.abs_rel == pytest.approx(0.0)


class TestGammaMetrics:
    def test_hand_computed(self) -> None:
        pred = np.array([0.005, 0.10, -0.10, 0.30, 0.0])
        gt = np.array([0.0, 0.12, 0.10, 0.20, 0.02])
        m = gamma_metrics(pred, gt)
        assert m.count == 5
        assert m.abs_diff == pytest.approx((0.005 + 0.02 + 0.2 + 0.1 + 0.02) / 5)
        assert m.rmse == pytest.approx(math.sqrt((0.005**2 + 0.02**2 + 0.2**2 + 0.1**2 + 0.02**2) / 5))
        # slog(g) = sign(g) ln(1 + |g| / 0.01)
        d = [
            math.log(1.5) - 0.0,
            math.log(11) - math.log(13),
            -math.log(11) - math.log(11),
            math.log(31) - math.log(21),
            0.0 - math.log(3),
        ]
        assert m.rmse_log == pytest.approx(math.sqrt(sum(x * x for x in d) / 5))
        # px0: |diff| 0.005 < 0.01 passes all; px1: ratio 1.2; px2: opposite signs, diff 0.2;
        # px3: ratio 1.5 (fails 1.25, passes 1.5625); px4: pred 0 -> no ratio test, diff 0.02.
        assert (m.a1, m.a2, m.a3) == pytest.approx((2 / 5, 3 / 5, 3 / 5))

    def test_sign_rule(self) -> None:
        # Same magnitude, opposite sign, beyond the tolerance: never correct.
        m = gamma_metrics(np.array([-0.05]), np.array([0.05]))
        assert m.a3 == 0.0
        # Opposite sign within the tolerance: correct.
        m = gamma_metrics(np.array([-0.004]), np.array([0.004]))
        assert m.a1 == 1.0
        # Both negative, ratio 1.1: correct through the ratio test.
        m = gamma_metrics(np.array([-0.22]), np.array([-0.2]))
        assert m.a1 == 1.0

    def test_non_finite_left_out(self) -> None:
        m = gamma_metrics(np.array([0.1, 0.2, np.nan]), np.array([np.inf, 0.2, 0.3]))
        assert m.count == 1 and m.abs_diff == 0.0


class TestMeanMetrics:
    def test_per_image_average_skips_empty(self) -> None:
        a = depth_metrics(np.array([3.0]), np.array([2.0]))  # abs_rel 0.5
        b = depth_metrics(np.array([4.0, 4.0]), np.array([4.0, 4.0]))  # abs_rel 0
        empty = depth_metrics(np.array([1.0]), np.array([0.0]))
        m = mean_metrics([a, b, empty])
        assert isinstance(m, DepthMetrics)
        assert m.abs_rel == pytest.approx(0.25)  # images weigh the same, not pixels
        assert m.count == 3 and m.median_scale is None

    def test_gamma_and_scale(self) -> None:
        g = mean_metrics([gamma_metrics(np.array([0.1]), np.array([0.0])), gamma_metrics(np.zeros(1), np.zeros(1))])
        assert isinstance(g, GammaMetrics) and g.abs_diff == pytest.approx(0.05)
        s = mean_metrics(
            [depth_metrics(np.array([1.0]), np.array([2.0]), median_scaling=True),
             depth_metrics(np.array([1.0]), np.array([4.0]), median_scaling=True)]
        )
        assert s.median_scale == pytest.approx(3.0)

    def test_mixed_types_raise(self) -> None:
        with pytest.raises(GeometryInputError):
            mean_metrics([depth_metrics(np.ones(1), np.ones(1)), gamma_metrics(np.ones(1), np.ones(1))])


def test_eigen_crop() -> None:
    m = eigen_crop_mask(100, 100)
    rows, cols = np.nonzero(m)
    # int(40.81) = 40 .. int(99.19) = 99 (exclusive); int(3.59) = 3 .. int(96.41) = 96
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (40, 98, 3, 95)
    assert eigen_crop_mask(375, 1242).sum() == 218 * 1153
