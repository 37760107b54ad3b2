"""The training loop, its step functions and the depth-only baseline objective, on tiny clips."""

from pathlib import Path

import numpy as np
import pytest
import torch

from adaptation.batch import TripletBatch
from adaptation.data.clips import read_clip, write_clip
from adaptation.losses import LossConfig
from adaptation.step import adaptation_step, compute_step_losses
from adaptation.synthetic.domains import render_clip
from adaptation.triplets import ClipFrames, PoseMode, SourceConfig, TripletSource, reference_normal
from adaptation.training import (
    TrainConfig,
    load_training_state,
    make_optimizer,
    self_supervised_step,
    sim_to_real_step,
    supervised_depth_step,
    supervised_gfm_step,
    train,
)
from models.checkpoint import load_checkpoint
from models.config import DepthNetConfig, GfMConfig
from models.registry import build_model

W, H = 128, 64


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> TripletSource:
    path = tmp_path_factory.mktemp("clips") / "kitti-like"
    write_clip(path, render_clip("kitti-like", 5, seed=3, width=W, height=H), domain="kitti-like")
    return TripletSource([ClipFrames.from_clip(read_clip(path))], (W, H),
                         SourceConfig(pose_mode=PoseMode.given, heldout_fraction=0.0))


def test_dataset_batches_carry_poses_and_ground_truth(dataset: TripletSource) -> None:
    batch = dataset.batch([0, 1])
    assert batch.frames.shape == (2, 3, 3, H, W)
    assert batch.poses is not None and batch.poses.shape == (2, 2, 4, 4)
    # driving forward: the next frame's camera is ahead, so points move towards it (t_z < 0)
    assert float(batch.poses[0, 1, 2, 3]) < 0 < float(batch.poses[0, 0, 2, 3])
    assert torch.equal(dataset.target_images([0, 1]), batch.frames[:, 1])
    targets = dataset.targets([0])
    assert targets.gamma.shape == (1, 1, H, W) and targets.valid.any()
    assert torch.all(targets.depth[targets.valid] > 0)


@pytest.mark.slow
def test_supervised_training_lowers_the_loss_and_resumes(dataset: TripletSource, tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = build_model(GfMConfig(height=H, width=W))
    out = tmp_path / "run.safetensors"
    first = train(model, dataset, TrainConfig(steps=6, batch_size=2, lr=1e-3, checkpoint_every=3),
                  supervised_gfm_step(model), out)
    losses = [h["total"] for h in first.history]
    assert losses[-1] < losses[0]
    saved = load_checkpoint(out).model
    for a, b in zip(saved.state_dict().values(), model.state_dict().values()):
        assert torch.equal(a, b)
    opt = make_optimizer(model, TrainConfig(steps=6))
    assert load_training_state(out.with_suffix(".state.safetensors"), opt) == 6
    # resuming a finished run with a larger budget continues from step 6
    more = train(model, dataset, TrainConfig(steps=8, batch_size=2, lr=1e-3), supervised_gfm_step(model), out,
                 resume=True)
    assert more.steps_done == 8 and len(more.history) == 2


def test_supervised_steps_see_their_images_through_their_augmentation(dataset: TripletSource) -> None:
    seen: list[torch.Tensor] = []

    def record(images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        seen.append(images)
        return torch.zeros_like(images)  # what the model trains on

    fed: list[torch.Tensor] = []
    for model in (build_model(GfMConfig(height=H, width=W)), build_model(DepthNetConfig(height=H, width=W))):
        model.register_forward_pre_hook(lambda module, args: fed.append(args[0].detach().clone()))
        step = (supervised_gfm_step if isinstance(model.config, GfMConfig) else supervised_depth_step)(model, record)
        train(model, dataset, TrainConfig(steps=2, batch_size=2), step)
    assert len(seen) == 4 and all(x.shape == (2, 3, H, W) for x in seen)
    assert len(fed) == 4 and all(not x.any() for x in fed)  # the networks saw what the augmentation returned
    assert all(0.0 <= float(x.min()) and float(x.max()) <= 1.0 and float(x.std()) > 0 for x in seen)


def test_sim_to_real_step_trains_on_both_sides_at_once(dataset: TripletSource) -> None:
    # the same clip stands in for the unlabeled real one: only its frames and poses are used there
    torch.manual_seed(0)
    model = build_model(GfMConfig(height=H, width=W))
    real = dataset
    summary = train(model, dataset, TrainConfig(steps=2, batch_size=2, freeze_batchnorm=False),
                    sim_to_real_step(model, real, LossConfig(), real_weight=0.5, real_batch_size=1))
    for h in summary.history:
        assert h["total"] == pytest.approx(h["gamma_bce"] + h["normal"] + 0.5 * h["real_total"], rel=1e-5)
        assert h["real_photo_depth"] > 0
    # the real term changes the update: the same model, batch and draws with its weight 0 and 1
    updated = []
    for weight in (0.0, 1.0):
        torch.manual_seed(1)
        probe = build_model(GfMConfig(height=H, width=W))
        opt = make_optimizer(probe, TrainConfig(steps=1))
        step = sim_to_real_step(probe, real, LossConfig(), real_weight=weight, real_batch_size=1, augment=lambda x, g: x)
        step(dataset, [0], opt, torch.Generator().manual_seed(0), TrainConfig(steps=1, freeze_batchnorm=False))
        updated.append([p.detach().clone() for p in probe.parameters()])
    assert any(not torch.equal(a, b) for a, b in zip(*updated))


def test_callback_can_stop_a_run(dataset: TripletSource) -> None:
    model = build_model(GfMConfig(height=H, width=W))
    step = self_supervised_step(model, LossConfig(use_homography_loss=False))
    summary = train(model, dataset, TrainConfig(steps=10, batch_size=1), step, callbacks=[lambda log: log.step >= 2])
    assert summary.steps_done == 2 and summary.stopped_early
    assert all(set(h) >= {"photo_depth", "normal"} for h in summary.history)


def test_depth_baseline_trains_supervised_and_self_supervised(dataset: TripletSource) -> None:
    torch.manual_seed(0)
    model = build_model(DepthNetConfig(height=H, width=W))
    summary = train(model, dataset, TrainConfig(steps=4, batch_size=2, lr=1e-3), supervised_depth_step(model))
    assert summary.history[-1]["total"] < summary.history[0]["total"]
    batch: TripletBatch = dataset.batch([0])
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    result = adaptation_step(model, batch, opt, LossConfig(use_homography_loss=False))
    assert result.updated and result.terms["photo_depth"] > 0


def test_depth_objective_is_lower_for_true_depth_than_for_wrong_depth(dataset: TripletSource) -> None:
    """The baseline's photometric term must prefer the ground-truth geometry."""
    batch = dataset.batch([1])
    gt = dataset.targets([1])
    far = torch.where(gt.valid, gt.depth, torch.full_like(gt.depth, 200.0))

    class Fixed(torch.nn.Module):
        def __init__(self, depth: torch.Tensor) -> None:
            super().__init__()
            self.depth = depth

        def forward(self, image: torch.Tensor):
            from models.depth_net import DepthNetOutput

            scales = [torch.nn.functional.interpolate(self.depth, scale_factor=0.5**s) for s in range(4)]
            return DepthNetOutput(disparity=[1.0 / d for d in scales], depth=scales)

    cfg = LossConfig(use_homography_loss=False, automask=False)
    with torch.no_grad():
        right = compute_step_losses(Fixed(far), batch, cfg).photo_depth
        wrong = compute_step_losses(Fixed(far * 0.6), batch, cfg).photo_depth
    assert right < 0.8 * wrong


def test_adaptation_keeps_batchnorm_statistics_unless_asked(dataset: TripletSource) -> None:
    model = build_model(GfMConfig(height=H, width=W))
    bn = next(m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d))
    before = bn.running_mean.clone()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    adaptation_step(model, dataset.batch([0]), opt, LossConfig(use_homography_loss=False))
    assert torch.equal(bn.running_mean, before)
    adaptation_step(model, dataset.batch([0]), opt, LossConfig(use_homography_loss=False), freeze_batchnorm=False)
    assert not torch.equal(bn.running_mean, before)


def test_pitched_domain_clips_carry_their_mounting_normal(tmp_path: Path) -> None:
    """Adaptation pulls the normal towards the clip's reference: a pitched rig must not
    fall back to the level-camera normal."""
    from adaptation.synthetic.domains import write_domain_clip

    path = write_domain_clip(tmp_path / "pitched", "low-pitched-bumpy", 3, seed=0, width=64, height=32)
    n = reference_normal(read_clip(path))
    gt = read_clip(path).load_ground_truth(1).normal
    assert n[2] < -0.15  # pitched 12 deg down: the up normal leans towards the camera
    assert float(np.degrees(np.arccos(np.clip(np.dot(n, gt), -1, 1)))) < 2.0


def test_schedule_warms_up_then_decays() -> None:
    from adaptation.training import _lr_at

    cfg = TrainConfig(steps=100, lr=1e-3, warmup_steps=10, min_lr_ratio=0.1)
    lrs = [_lr_at(s, cfg) for s in range(100)]
    assert lrs[0] < lrs[5] < lrs[9] < 1e-3 and lrs[10] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:])) and lrs[-1] == pytest.approx(1e-4, rel=0.05)
    assert TrainConfig(steps=30).warmup == 3 and TrainConfig(steps=10_000).warmup == 50


def test_normal_head_gets_its_own_learning_rate(dataset: TripletSource) -> None:
    """The normal head runs at normal_head_lr_scale x the LR (the gauge direction is flat)."""
    model = build_model(GfMConfig(height=H, width=W))
    head = [p.detach().clone() for p in model.normal_head.parameters()]
    step = self_supervised_step(model, LossConfig(use_homography_loss=False))
    train(model, dataset, TrainConfig(steps=2, batch_size=1, normal_head_lr_scale=0.0, warmup_steps=0), step)
    assert all(torch.equal(a, b) for a, b in zip(head, model.normal_head.parameters()))
    assert not torch.equal(model.decoder.state_dict()[next(iter(model.decoder.state_dict()))],
                           build_model(GfMConfig(height=H, width=W)).decoder.state_dict()[next(iter(model.decoder.state_dict()))])


def test_should_stop_ends_the_run_before_a_step_and_counts_applied_steps(dataset: TripletSource) -> None:
    model = build_model(GfMConfig(height=H, width=W))
    asked: list[int] = []

    def stop() -> bool:
        asked.append(1)
        return len(asked) > 2

    summary = train(model, dataset, TrainConfig(steps=10, batch_size=1), self_supervised_step(
        model, LossConfig(use_homography_loss=False)), should_stop=stop)
    assert summary.steps_done == 2 and summary.stopped_early
    assert summary.applied_steps == 2 and summary.skipped_steps == 0


def test_a_resumed_run_equals_an_uninterrupted_one_posenet_included(dataset: TripletSource, tmp_path: Path) -> None:
    from adaptation.adapt import build_posenet

    threads = torch.get_num_threads()
    torch.set_num_threads(1)

    def run(out: Path, *, stop_after: int | None = None, resume: bool = False) -> list[torch.nn.Module]:
        torch.manual_seed(1 if resume else 0)  # a resumed process starts from other weights: all replaced
        model, posenet = build_model(GfMConfig(height=H, width=W)), build_posenet((W, H))
        cfg = TrainConfig(steps=4, batch_size=2, lr=1e-3, checkpoint_every=100, seed=5, freeze_batchnorm=False)
        train(model, dataset, cfg, self_supervised_step(model, LossConfig(), posenet), out,
              extra=posenet, resume=resume,
              callbacks=[lambda log: stop_after is not None and log.step >= stop_after])  # interrupted
        return [model, posenet]

    try:
        straight = run(tmp_path / "straight.safetensors")
        run(tmp_path / "split.safetensors", stop_after=2)
        resumed = run(tmp_path / "split.safetensors", resume=True)
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(straight, resumed):
        sa, sb = a.state_dict(), b.state_dict()
        drifted = [k for k in sa if not torch.equal(sa[k], sb[k])]
        assert not drifted, f"the resumed run drifted from the uninterrupted one: {drifted[:5]}"
