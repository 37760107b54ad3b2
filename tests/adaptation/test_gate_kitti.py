"""The gate on real footage, in the default suite: KITTI odometry 04 (frames 0-40, poses estimated
as for any pose-less clip, ``../shared/data`` beside the clone or ``GFM_KITTI_DIR``; skipped
without it). The synthetic-only base (the shipped default has seen frames 0-40 in its real-data
phase) adapted for 20 steps is better on the LiDAR ground truth of frames 41-50, which it never saw, and
the gate accepts it with its default thresholds; the same candidate with its gamma halved (objects
half as tall, the road unchanged) is rejected by the photometric check."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from adaptation.adapt import AdaptConfig, adapt
from adaptation.data.clips import read_clip
from adaptation.evaluation.evaluate import EvalConfig, evaluate_model
from adaptation.gate import GateConfig, evaluate_gate, load_canary
from adaptation.losses import LossConfig
from adaptation.training import TrainConfig
from adaptation.triplets import ClipFrames, PoseMode, SourceConfig, TripletSource
from models.checkpoint import load_checkpoint
from models.gfm import NUM_SCALES, GfMOutput
from models.registry import SYNTHETIC_BASE_WEIGHTS

KITTI = Path(os.environ.get("GFM_KITTI_DIR") or Path(__file__).resolve().parents[3] / "shared" / "data"
             / "kitti-odometry-04")
pytestmark = pytest.mark.skipif(not (KITTI / "calib.txt").exists(), reason=f"KITTI odometry 04 not at {KITTI}")


class Halved(torch.nn.Module):
    """A network with its gamma halved."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model, self.config = model, model.config

    def forward(self, image: torch.Tensor, num_scales: int = NUM_SCALES) -> GfMOutput:
        out = self.model(image, num_scales=num_scales)
        return GfMOutput(gamma=[0.5 * g for g in out.gamma], sigmoid=out.sigmoid, normal=out.normal, logits=out.logits)


@pytest.fixture(scope="module")
def adapted():  # noqa: ANN201
    torch.manual_seed(0)
    parent = load_checkpoint(SYNTHETIC_BASE_WEIGHTS).model.eval()
    kitti = read_clip(KITTI)
    source = TripletSource([ClipFrames.from_clip(kitti.frames(0, 41))], (parent.config.width, parent.config.height),
                           SourceConfig(pose_mode=PoseMode.estimated))
    outcome = adapt(parent, source, AdaptConfig(train=TrainConfig(steps=20, batch_size=2, lr=1e-4, seed=0,
                                                                  checkpoint_every=10**9)))
    return parent, outcome, source, kitti.frames(41, 51)


def test_a_genuinely_adapted_candidate_is_better_on_ground_truth_and_accepted(adapted):
    parent, outcome, _, held_out = adapted
    cfg = EvalConfig(eigen_crop=True)
    before, after = (next(b for b in evaluate_model(m, [held_out], cfg).bins if b.max_depth == 80.0)
                     for m in (parent, outcome.model))
    assert after.depth.abs_rel < before.depth.abs_rel and after.gamma.abs_diff < before.gamma.abs_diff
    assert outcome.gate.passed, outcome.gate.reasons
    assert outcome.gate.metrics["photometric_mask_fraction"] > 0.3


def test_a_broken_candidate_on_real_frames_is_rejected(adapted):
    parent, outcome, source, _ = adapted
    r = evaluate_gate(Halved(outcome.model), parent, source.heldout_batch(), LossConfig(), GateConfig(),
                      load_canary())
    assert not r.passed
    assert not r.check("photometric").passed
