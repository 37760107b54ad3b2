"""Evaluation with oracle models that return the ground truth: the pipeline must score them
(near) perfectly through both gamma paths, and resize predictions to the GT resolution."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from adaptation.data.clips import Clip, read_clip, write_clip
from adaptation.evaluation.evaluate import EvalConfig, evaluate_model
from adaptation.synthetic import render_clip
from models.config import DepthNetConfig, GfMConfig
from models.depth_net import DepthNet, DepthNetOutput
from models.gfm import GfM, GfMOutput
from models.predict import RansacOptions

W, H = 128, 64
FAST = RansacOptions(iterations=300)


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Clip:
    root: Path = tmp_path_factory.mktemp("eval") / "clip"
    write_clip(root, render_clip("kitti-like", 3, seed=5, width=W, height=H), domain="kitti-like")
    return read_clip(root)


def _frames(clip: Clip) -> list:
    return [clip.load_ground_truth(i) for i in range(len(clip))]


def _oracle_gfm(clip: Clip, size: tuple[int, int]) -> GfM:
    """A GfM whose forward returns frame i's GT gamma (resized to ``size``) on its i-th call."""
    model = GfM(GfMConfig(height=size[0], width=size[1]))
    gts, calls = _frames(clip), iter(range(len(clip)))

    def forward(image: torch.Tensor, num_scales: int = 4) -> GfMOutput:
        gt = gts[next(calls)]
        g = torch.from_numpy(gt.gamma)[None, None]
        g = torch.nn.functional.interpolate(g, size=size, mode="nearest")
        return GfMOutput(gamma=[g], sigmoid=[g], normal=torch.from_numpy(gt.normal).float()[None])

    model.forward = forward  # type: ignore[method-assign]
    return model


def _oracle_depth(clip: Clip) -> DepthNet:
    model = DepthNet(DepthNetConfig(height=H, width=W))
    gts, calls = _frames(clip), iter(range(len(clip)))

    def forward(image: torch.Tensor, num_scales: int = 4) -> DepthNetOutput:
        gt = gts[next(calls)]
        d = torch.from_numpy(np.where(gt.valid, gt.depth, 300.0).astype(np.float32))[None, None]
        return DepthNetOutput(disparity=[1.0 / d], depth=[d])

    model.forward = forward  # type: ignore[method-assign]
    return model


def test_oracle_gfm_direct_path_is_near_perfect(clip: Clip) -> None:
    report = evaluate_model(_oracle_gfm(clip, (H, W)), [clip], EvalConfig(ransac=FAST))
    assert report.architecture == "gfm" and report.gamma_path == "direct" and report.frames == 3
    o = report.overall
    assert o.gamma.abs_diff < 1e-6 and o.gamma.a1 == 1.0
    # Depth uses the clip's (mean) camera height: off only by the per-frame height jitter.
    assert o.depth.abs_rel < 0.01 and o.depth.a1 > 0.99
    assert o.depth_median_scaled.median_scale == pytest.approx(1.0, abs=0.01)
    assert report.normal_error_deg == pytest.approx(0.0, abs=1e-3)
    assert [b.depth.count for b in report.bins] == sorted(b.depth.count for b in report.bins)


def test_oracle_depth_ransac_path(clip: Clip) -> None:
    report = evaluate_model(_oracle_depth(clip), [clip], EvalConfig(ransac=FAST))
    assert report.architecture == "depth" and report.gamma_path == "ransac"
    o = report.overall
    assert o.depth.abs_rel < 1e-6
    # Gamma from a fitted plane differs from exact gamma by the road's 1 % camber: with a 1 cm
    # threshold RANSAC locks onto one side of the crown (about 1.3 deg of roll, h_c 1.60 m
    # instead of 1.65 m), which costs about 0.012 of gamma Abs Diff on this scene.
    assert o.gamma.abs_diff < 0.02 and o.gamma.a1 > 0.7
    assert report.normal_error_deg < 2.0
    assert "depth (metric)" in report.format_table()


def test_predictions_are_resized_to_gt_resolution(clip: Clip) -> None:
    # The model runs at half resolution; metrics still come out at the clip's 128x64.
    report = evaluate_model(_oracle_gfm(clip, (H // 2, W // 2)), [clip], EvalConfig(ransac=FAST))
    assert "resized to the ground-truth resolution" in report.resolution
    assert report.overall.gamma.count == sum(int((gt.valid & (gt.depth <= 80)).sum()) for gt in _frames(clip))
    assert report.overall.depth.abs_rel < 0.1
