"""adaptation/step.py: one adaptation step and its losses, with tiny fake networks."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pytest
import torch
import torch.nn.functional as F

from adaptation.losses import LossConfig
from adaptation.step import adaptation_step, compute_step_losses, pose_anchor_loss, source_views
from models.checks import GeometryInputError

B, H, W = 2, 32, 64


@dataclass
class FakeGfMOutput:
    gamma: list[torch.Tensor]
    sigmoid: list[torch.Tensor]
    normal: torch.Tensor


@dataclass
class FakePose:
    axisangle: torch.Tensor
    translation: torch.Tensor


class FakeGfM(torch.nn.Module):
    """One conv for the sigmoid pyramid and a learned normal: the GfMOutput contract, tiny."""

    def __init__(self, nan: bool = False) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 1, 3, padding=1)
        self.normal_param = torch.nn.Parameter(torch.tensor([0.02, -1.0, -0.05]))
        self.nan = nan

    def forward(self, image: torch.Tensor) -> FakeGfMOutput:
        logits = self.conv(image) * (math.nan if self.nan else 1.0)
        sigmoid = [torch.sigmoid(F.avg_pool2d(logits, 2**s) if s else logits) for s in range(4)]
        gamma = [0.3 * s - 0.1 for s in sigmoid]
        normal = F.normalize(self.normal_param, dim=0).expand(image.shape[0], 3)
        return FakeGfMOutput(gamma=gamma, sigmoid=sigmoid, normal=normal)


class FakePoseNet(torch.nn.Module):
    """Target->source pose from the mean of the stacked pair (small, learnable)."""

    def __init__(self) -> None:
        super().__init__()
        self.linear = torch.nn.Linear(6, 6)

    def forward(self, target: torch.Tensor, source: torch.Tensor) -> FakePose:
        pose = 0.01 * self.linear(torch.cat([target, source], 1).mean(dim=(2, 3)))
        return FakePose(axisangle=pose[:, :3], translation=pose[:, 3:] + torch.tensor([0.0, 0.0, -0.5]))


def params_of(*modules: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for m in modules for p in m.parameters()]


def changed(before: list[torch.Tensor], *modules: torch.nn.Module) -> bool:
    after = params_of(*modules)
    return all(not torch.equal(a, b) for a, b in zip(before, after))


# --------------------------------------------------------------------------- step


def test_adaptation_step_with_poses_updates_parameters(make_triplet_batch) -> None:
    torch.manual_seed(0)
    model = FakeGfM()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    before = params_of(model)
    result = adaptation_step(model, make_triplet_batch(), optimizer, LossConfig(use_homography_loss=False))
    assert result.updated and result.skipped_reason is None
    assert all(math.isfinite(v) for v in result.terms.values())
    assert result.terms["homography"] == 0.0 and result.terms["photo_depth"] > 0
    assert math.isfinite(result.grad_norm) and result.grad_norm > 0
    assert changed(before, model)


def test_adaptation_step_with_posenet_updates_both_networks(make_triplet_batch) -> None:
    torch.manual_seed(0)
    model, posenet = FakeGfM(), FakePoseNet()
    optimizer = torch.optim.Adam([*model.parameters(), *posenet.parameters()], lr=1e-2)
    before = params_of(model, posenet)
    result = adaptation_step(model, make_triplet_batch(with_poses=False), optimizer, LossConfig(), posenet=posenet,
                             max_grad_norm=1.0)
    assert result.updated
    assert all(math.isfinite(v) for v in result.terms.values()) and result.terms["homography"] > 0
    assert changed(before, model, posenet)


def test_adaptation_step_needs_poses_or_posenet(make_triplet_batch) -> None:
    model = FakeGfM()
    with pytest.raises(GeometryInputError, match="no posenet"):
        adaptation_step(model, make_triplet_batch(with_poses=False), torch.optim.SGD(model.parameters(), lr=0.1), LossConfig())


def test_posenet_poses_warp_and_batch_poses_anchor_them(make_triplet_batch) -> None:
    """Learned-pose mode: the PoseNet's poses are used, the batch's fixed poses anchor their
    translation (L_anchor = mean |t_posenet - t_fixed|, m)."""
    batch = make_triplet_batch()
    posenet = FakePoseNet()
    views = source_views(batch, posenet=posenet)
    assert not torch.allclose(views[0].t, batch.poses[:, 0, :3, 3])
    assert torch.equal(source_views(batch)[0].t, batch.poses[:, 0, :3, 3])
    expected = torch.stack([(v.t - batch.poses[:, i, :3, 3]).abs().mean() for i, v in enumerate(views)]).mean()
    torch.testing.assert_close(pose_anchor_loss(views, batch), expected)
    cfg = LossConfig(automask=False)
    torch.manual_seed(0)
    with_anchor = compute_step_losses(FakeGfM(), batch, cfg, posenet)
    torch.manual_seed(0)
    without = compute_step_losses(FakeGfM(), batch, replace(cfg, w_pose_anchor=0.0), posenet)
    assert with_anchor.pose_anchor == pytest.approx(float(expected.detach()), rel=1e-5) and without.pose_anchor > 0
    assert float((with_anchor.total - without.total).detach()) == pytest.approx(cfg.w_pose_anchor * float(expected.detach()), rel=1e-4)


def test_posenet_batchnorm_trains_while_the_model_stays_frozen(make_triplet_batch) -> None:
    """A PoseNet is trained in this run, so its BatchNorm statistics must move; the adapted
    model's (from a trained checkpoint) must not."""
    from models.config import PoseNetConfig
    from models.registry import build_model

    model = FakeGfM()
    posenet = build_model(PoseNetConfig(height=H, width=W))
    bn = next(m for m in posenet.modules() if isinstance(m, torch.nn.BatchNorm2d))
    before = bn.running_mean.clone()
    optimizer = torch.optim.Adam([*model.parameters(), *posenet.parameters()], lr=1e-4)
    adaptation_step(model, make_triplet_batch(), optimizer, LossConfig(), posenet=posenet)
    assert bn.training and not torch.equal(bn.running_mean, before)


def test_adaptation_step_skips_non_finite_loss(make_triplet_batch) -> None:
    model = FakeGfM(nan=True)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    before = params_of(model)
    result = adaptation_step(model, make_triplet_batch(), optimizer, LossConfig())
    assert not result.updated and result.skipped_reason is not None
    assert all(torch.equal(a, b) for a, b in zip(before, params_of(model)))


def test_compute_step_losses_scores_without_updating(make_triplet_batch) -> None:
    model = FakeGfM()
    before = params_of(model)
    with torch.no_grad():
        terms = compute_step_losses(model, make_triplet_batch(), LossConfig(automask=False))
    assert not terms.total.requires_grad and math.isfinite(terms.as_dict()["photo_depth"])
    assert all(torch.equal(a, b) for a, b in zip(before, params_of(model)))


def test_a_few_steps_reduce_the_loss(make_triplet_batch) -> None:
    """The objective goes down on a fixed batch (gradients point the right way). Without
    L_homo: its road mask is detached by design (the paper's), so on these random frames a
    moving normal reshapes the mask and the term is not a descent direction."""
    torch.manual_seed(0)
    model = FakeGfM()
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-2)
    batch, cfg = make_triplet_batch(), LossConfig(automask=False, scales=(0,), w_homo=0.0)
    first = adaptation_step(model, batch, optimizer, cfg).terms["total"]
    for _ in range(5):
        last = adaptation_step(model, batch, optimizer, cfg).terms["total"]
    assert last < first


def test_a_fresh_posenet_starts_at_the_fixed_poses(make_triplet_batch) -> None:
    """Learned-pose mode corrects the batch's metric poses: an untrained PoseNet (outputs
    about 0.01) must not start from 'no motion' (which diverged on KITTI 04)."""
    from models.config import PoseNetConfig
    from models.registry import build_model

    torch.manual_seed(0)
    batch = make_triplet_batch()
    posenet = build_model(PoseNetConfig(height=H, width=W)).eval()
    with torch.no_grad():
        views = source_views(batch, posenet)
    for i, view in enumerate(views):
        R_fixed, t_fixed = batch.source_pose(i)
        assert float((view.t - t_fixed).abs().max()) < 0.05
        assert float((view.R - R_fixed).abs().max()) < 0.05
        assert not torch.equal(view.t, t_fixed)  # and it is a correction, not a copy


def test_keep_holds_the_model_to_its_frozen_parent(make_triplet_batch) -> None:
    """``L_keep`` is exactly 0 for the parent itself and positive once the model has moved, on
    the pixels whose parent depth gives the batch's motion under a pixel of parallax; with
    ``w_keep`` 0 the parent changes nothing, and a step pulls a moved model back towards it."""
    import copy

    from adaptation.losses import unobservable_pixels
    from adaptation.step import parent_view

    torch.manual_seed(0)
    batch, cfg = make_triplet_batch(), LossConfig(automask=False, w_keep=1.0, keep_parallax_px=4.0)
    parent = FakeGfM().eval()
    model = copy.deepcopy(parent)
    view = parent_view(parent, batch, cfg)
    held = unobservable_pixels(view.depth, batch.K, source_views(batch), cfg.keep_parallax_px)
    assert 0 < held.float().mean() < 1
    same = compute_step_losses(model, batch, cfg, parent=parent)
    assert same.keep == 0.0 and same.keep_fraction == pytest.approx(float(held.float().mean()))
    with torch.no_grad():
        model.conv.bias += 0.5
    moved = compute_step_losses(model, batch, cfg, parent=parent)
    assert moved.keep > 0
    off = compute_step_losses(model, batch, replace(cfg, w_keep=0.0), parent=parent)
    assert off.keep == 0.0 and torch.equal(off.total, compute_step_losses(model, batch, replace(cfg, w_keep=0.0)).total)
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-4)
    before = float(model.conv.bias.detach())
    adaptation_step(model, batch, optimizer, replace(cfg, w_keep=1e3), parent=parent)
    assert abs(float((model.conv.bias - parent.conv.bias).detach())) < abs(before - float(parent.conv.bias.detach()))


def test_keep_refuses_a_training_mode_parent_and_a_depth_only_model(make_triplet_batch) -> None:
    """A parent in training mode would move its BatchNorm statistics, and a depth-only model has
    no gamma to hold: both are told, not run."""
    from models.config import DepthNetConfig
    from models.registry import build_model

    batch, cfg = make_triplet_batch(), LossConfig(w_keep=1.0)
    with pytest.raises(ValueError, match="eval mode"):
        compute_step_losses(FakeGfM(), batch, cfg, parent=FakeGfM().train())
    depth_only = build_model(DepthNetConfig(height=H, width=W)).eval()
    with pytest.raises(GeometryInputError, match="depth-only"):
        compute_step_losses(depth_only, batch, cfg, parent=FakeGfM().eval())
    with pytest.raises(GeometryInputError, match="depth-only"):
        compute_step_losses(FakeGfM(), batch, cfg, parent=depth_only)
    assert compute_step_losses(depth_only, batch, replace(cfg, w_keep=0.0), parent=depth_only).keep == 0.0
