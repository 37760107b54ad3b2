"""The one training loop: `gfm train`, `gfm adapt`, the service worker and the benchmarks.

A thin loop: sample triplets from the one :class:`adaptation.triplets.TripletSource`, call
one step function (the shared self-supervised `adaptation_step`, or the supervised step
for base-weight pretraining), report through callbacks (progress, cancellation),
checkpoint. One optimiser and schedule (:class:`TrainConfig`: AdamW, cosine LR, gradient
clipping) for every caller. Resuming reads the last training state (safetensors, never pickle).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save

from adaptation.augment import base_training_augment
from adaptation.losses import LossConfig
from adaptation.step import StepResult, adaptation_step, apply_update, compute_step_losses, train_mode
from adaptation.triplets import SupervisedTargets, TripletSource
from models.checkpoint import save_checkpoint
from models.files import atomic_write_bytes
from models.gamma_map import GammaRange, sigmoid_from_gamma


BASE_TRAINING_LR = 2e-4
"""Peak learning rate of ``gfm train`` (a model trained, not adapted: twice the adaptation rate)."""


@dataclass(frozen=True)
class TrainConfig:
    """Options of one training run.

    Attributes:
        steps: optimiser updates to run in total (a resumed run counts the earlier ones).
        batch_size: triplets per update (2: the service's and ``gfm adapt``'s default).
        lr: peak learning rate of the cosine schedule (AdamW, as in the paper); 1e-4 adapts a
            trained checkpoint (the service, ``gfm adapt``), :data:`BASE_TRAINING_LR` trains one.
        weight_decay: AdamW weight decay.
        checkpoint_every: steps between checkpoints (and training-state saves).
        seed: seed of the triplet sampler.
        time_budget_s: stop early after this many seconds (None: no limit).
        min_lr_ratio: the cosine schedule ends at ``lr * min_lr_ratio`` (1.0: constant LR).
        max_grad_norm: the total gradient norm is clipped to this.
        warmup_steps: linear LR warm-up from 0 over this many steps (None: a tenth of
            ``steps``, at most 50). Adam's first updates move every weight by about the LR
            whatever its gradient; without warm-up they undo a trained model's fit.
        normal_head_lr_scale: LR multiplier of a GfM's normal head. The photometric loss is
            flat along the gauge (METHOD.md identity 5), so under Adam's per-weight scaling
            the head drifts with gradient noise at the full LR (measured: 5 deg in 3 steps
            at 1e-4 on a synthetic clip).
        freeze_batchnorm: keep the model's BatchNorm statistics fixed: True for a model
            from a trained checkpoint (adaptation), False for a fresh one (training).
    """

    steps: int
    batch_size: int = 2
    lr: float = 1e-4
    weight_decay: float = 1e-2
    checkpoint_every: int = 100
    seed: int = 0
    time_budget_s: float | None = None
    min_lr_ratio: float = 0.05
    max_grad_norm: float = 5.0
    freeze_batchnorm: bool = True
    warmup_steps: int | None = None
    normal_head_lr_scale: float = 0.1

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("steps and batch_size must be >= 1")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be a positive number, got {self.lr}")
        if not (0 < self.min_lr_ratio <= 1):
            raise ValueError(f"min_lr_ratio must be in (0, 1], got {self.min_lr_ratio}")
        if not (self.max_grad_norm > 0):
            raise ValueError(f"max_grad_norm must be > 0, got {self.max_grad_norm}")
        if self.warmup_steps is not None and self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if not (0 <= self.normal_head_lr_scale <= 1):
            raise ValueError(f"normal_head_lr_scale must be in [0, 1], got {self.normal_head_lr_scale}")

    @property
    def warmup(self) -> int:
        """Warm-up steps in effect."""
        return self.warmup_steps if self.warmup_steps is not None else min(50, self.steps // 10)


@dataclass
class StepLog:
    """What one step reports to callbacks."""

    step: int
    total: int
    terms: dict[str, float]
    lr: float
    elapsed_s: float
    updated: bool = True


@dataclass
class TrainSummary:
    """What a run did. ``applied_steps`` counts updates that changed the weights (a
    non-finite loss or gradient skips one); ``stopped_early``: a callback or the time
    budget ended the run before ``cfg.steps``."""

    steps_done: int
    elapsed_s: float
    history: list[dict[str, float]] = field(default_factory=list)
    stopped_early: bool = False
    applied_steps: int = 0
    skipped_steps: int = 0


Callback = Callable[[StepLog], bool | None]
"""Called after every step; returning True stops the run (cancellation)."""

ShouldStop = Callable[[], bool]
"""Asked before every step; True stops the run before it (cancellation)."""


def supervised_loss(
    logits: list[torch.Tensor],
    normal: torch.Tensor,
    targets: SupervisedTargets,
    gamma_range: GammaRange,
    alpha: float,
) -> dict[str, torch.Tensor]:
    """Binary cross-entropy between the decoder's sigmoid and the ground truth mapped into the
    same signed-log space (a soft target in [0, 1]), at every scale, plus 1 - cos between
    predicted and true road normals. Also returns the L1 error in that space, for logging.

    Cross-entropy on the logits, not L1 on the sigmoid: road gamma 0 sits at s ~ 0.04 with
    the KITTI range, and an L1 loss drove the sigmoid into saturation (s -> 0, no gradient)
    within a few dozen steps in our runs; the logit gradient ``s - s_gt`` never vanishes.

    Args:
        logits: the decoder's pre-sigmoid outputs, scale 0 first, each ``(B, 1, H/2^s, W/2^s)``.
        normal: ``(B, 3)`` predicted unit normals.
        targets: ground truth at full model resolution.
    """
    gt = targets.gamma.clamp(gamma_range.min, gamma_range.max)
    s_gt = sigmoid_from_gamma(gt, gamma_range, alpha)
    valid = targets.valid.float()
    denom = valid.sum().clamp(min=1.0)
    size = targets.gamma.shape[-2:]
    bce_terms, l1_terms = [], []
    for z in logits:
        z_full = F.interpolate(z, size=size, mode="bilinear", align_corners=False)
        bce = F.binary_cross_entropy_with_logits(z_full, s_gt, reduction="none")
        bce_terms.append((bce * valid).sum() / denom)
        l1_terms.append(((torch.sigmoid(z_full) - s_gt).abs() * valid).sum() / denom)
    gamma_loss = torch.stack(bce_terms).mean()
    normal_loss = (1.0 - (normal * targets.normal).sum(dim=1)).mean()
    return {"total": gamma_loss + normal_loss, "gamma_bce": gamma_loss,
            "gamma_l1": torch.stack(l1_terms).mean().detach(), "normal": normal_loss}


StepFn = Callable[[TripletSource, list[int], torch.optim.Optimizer, torch.Generator, TrainConfig], StepResult]
"""One update on the training triplets ``indices`` of a source."""


Augment = Callable[[torch.Tensor, torch.Generator], torch.Tensor]
"""Photometric augmentation of a ``(B, 3, H, W)`` batch in [0, 1], drawing from the generator."""


def supervised_gfm_step(model: torch.nn.Module, augment: Augment = base_training_augment) -> StepFn:
    """Supervised updates of a GfM model on synthetic gamma and normal ground truth, on
    images through ``augment`` (default: colour jitter and the sensor model)."""

    def step(data: TripletSource, indices: list[int], optimizer: torch.optim.Optimizer,
             generator: torch.Generator, cfg: TrainConfig) -> StepResult:
        terms = _supervised_gfm_terms(model, data, indices, generator, cfg, augment)
        return apply_update(terms["total"], optimizer, cfg.max_grad_norm, {k: float(v.detach()) for k, v in terms.items()})

    return step


def _supervised_gfm_terms(model: torch.nn.Module, data: TripletSource, indices: list[int], generator: torch.Generator,
                          cfg: TrainConfig, augment: Augment) -> dict[str, torch.Tensor]:
    """:func:`supervised_loss` of ``model`` (put in training mode) on the augmented targets ``indices``."""
    train_mode(model, cfg.freeze_batchnorm)
    out = model(augment(data.target_images(indices), generator))
    mcfg = model.config
    return supervised_loss(out.logits, out.normal, data.targets(indices), GammaRange(mcfg.gamma_min, mcfg.gamma_max),
                           mcfg.alpha)


def sim_to_real_step(model: torch.nn.Module, real: TripletSource, loss_cfg: LossConfig, real_weight: float,
                     real_batch_size: int, augment: Augment = base_training_augment) -> StepFn:
    """One update on both sides of the sim-to-real gap: :func:`supervised_gfm_step`'s loss on the
    synthetic batch plus ``real_weight`` times the shared self-supervised objective
    (:func:`adaptation.step.compute_step_losses`, the adaptation loop's) on ``real_batch_size``
    triplets of the unlabeled real clips in ``real``, drawn from the same generator.
    Logged terms: the supervised ones and the real objective's, prefixed ``real_``."""
    device = next(model.parameters()).device

    def step(data: TripletSource, indices: list[int], optimizer: torch.optim.Optimizer,
             generator: torch.Generator, cfg: TrainConfig) -> StepResult:
        terms = _supervised_gfm_terms(model, data, indices, generator, cfg, augment)
        real_terms = compute_step_losses(model, real.batch(_sample(len(real), real_batch_size, generator)).to(device),
                                         loss_cfg)
        total = terms["total"] + real_weight * real_terms.total
        logged = {k: float(v.detach()) for k, v in terms.items()}
        logged.update({f"real_{k}": v for k, v in real_terms.as_dict().items()}, total=float(total.detach()))
        return apply_update(total, optimizer, cfg.max_grad_norm, logged)

    return step


def supervised_depth_step(model: torch.nn.Module, augment: Augment = base_training_augment) -> StepFn:
    """Supervised updates of the depth-only baseline: L1 on log depth at every scale."""

    def step(data: TripletSource, indices: list[int], optimizer: torch.optim.Optimizer,
             generator: torch.Generator, cfg: TrainConfig) -> StepResult:
        train_mode(model, cfg.freeze_batchnorm)
        images = augment(data.target_images(indices), generator)
        targets = data.targets(indices)
        out = model(images)
        valid = targets.valid & (targets.depth > 0)
        log_gt = targets.depth.clamp(min=1e-3).log()
        terms = []
        for depth in out.depth:
            full = F.interpolate(depth, size=log_gt.shape[-2:], mode="bilinear", align_corners=False)
            terms.append((full.log() - log_gt).abs()[valid].mean())
        total = torch.stack(terms).mean()
        return apply_update(total, optimizer, cfg.max_grad_norm,
                            {"total": float(total.detach()), "log_depth_l1": float(total.detach())})

    return step


def self_supervised_step(model: torch.nn.Module, loss_cfg: LossConfig,
                         posenet: torch.nn.Module | None = None, parent: torch.nn.Module | None = None) -> StepFn:
    """The shared self-supervised `adaptation_step`, on the source's triplets (moved to the
    model's device); ``parent``: the frozen network it started from, for ``L_keep``."""
    device = next(model.parameters()).device

    def step(data: TripletSource, indices: list[int], optimizer: torch.optim.Optimizer,
             generator: torch.Generator, cfg: TrainConfig) -> StepResult:
        return adaptation_step(model, data.batch(indices).to(device), optimizer, loss_cfg, posenet=posenet,
                               max_grad_norm=cfg.max_grad_norm, freeze_batchnorm=cfg.freeze_batchnorm, parent=parent)

    return step


def _lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to ``cfg.lr``, then cosine decay to ``cfg.lr * cfg.min_lr_ratio``."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / (cfg.warmup + 1)
    progress = min((step - cfg.warmup) / max(cfg.steps - cfg.warmup, 1), 1.0)
    low = cfg.lr * cfg.min_lr_ratio
    return low + 0.5 * (cfg.lr - low) * (1.0 + math.cos(math.pi * progress))


def _param_groups(model: torch.nn.Module, extra: list[torch.nn.Parameter], cfg: TrainConfig) -> list[dict]:
    """AdamW groups: the model's trainable parameters (its normal head at
    ``normal_head_lr_scale``), then ``extra``. Frozen parameters (``requires_grad`` False: an
    adapter-mode run, :func:`models.adapters.set_trainable`) are in no group."""
    head = getattr(model, "normal_head", None)
    head_ids = {id(p) for p in head.parameters()} if isinstance(head, torch.nn.Module) else set()
    trainable = [p for p in model.parameters() if p.requires_grad]
    groups = [{"params": [p for p in trainable if id(p) not in head_ids], "lr_scale": 1.0}]
    if any(id(p) in head_ids for p in trainable):
        groups.append({"params": [p for p in trainable if id(p) in head_ids], "lr_scale": cfg.normal_head_lr_scale})
    if extra:
        groups.append({"params": list(extra), "lr_scale": 1.0})
    return groups


def _state_path(out_path: Path) -> Path:
    return out_path.with_suffix(".state.safetensors")


def save_training_state(path: Path, optimizer: torch.optim.Optimizer, step: int,
                        generator: torch.Generator | None = None, extra: torch.nn.Module | None = None) -> None:
    """Optimizer tensors, the sampler's ``generator`` state (with torch's global RNG state), and
    the ``extra`` module's state (a PoseNet's, which the model checkpoint does not hold) as
    safetensors; hyper-parameters and the step as JSON metadata."""
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, float]] = {}
    for idx, slots in state["state"].items():
        for name, value in slots.items():
            if torch.is_tensor(value) and value.dim() > 0:
                tensors[f"{idx}.{name}"] = value.contiguous()
            else:
                scalars.setdefault(str(idx), {})[name] = float(value)
    if generator is not None:
        tensors["sampler.generator"] = generator.get_state()
        tensors["sampler.torch_rng"] = torch.get_rng_state()  # auto-masking's tie-break noise draws from it
    for name, value in (extra.state_dict() if extra is not None else {}).items():
        tensors[f"extra.{name}"] = value.detach().cpu().contiguous()
    meta = {"step": str(step), "param_groups": json.dumps(state["param_groups"]),
            "scalars": json.dumps(scalars)}
    atomic_write_bytes(path, save(tensors, metadata=meta))


def load_training_state(path: Path, optimizer: torch.optim.Optimizer, generator: torch.Generator | None = None,
                        extra: torch.nn.Module | None = None) -> int:
    """Restore what `save_training_state` wrote (into ``generator``, torch's global RNG and
    ``extra`` too, where it holds them); returns the step it was saved at."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
    tensors = load_file(str(path))
    sampler, global_rng = tensors.pop("sampler.generator", None), tensors.pop("sampler.torch_rng", None)
    if generator is not None and sampler is not None:
        generator.set_state(sampler)
        if global_rng is not None:
            torch.set_rng_state(global_rng)
    extras = {k[len("extra."):]: tensors.pop(k) for k in [k for k in tensors if k.startswith("extra.")]}
    if extra is not None and extras:
        extra.load_state_dict(extras)
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = value
    for idx, slots in json.loads(meta["scalars"]).items():
        for name, value in slots.items():
            state.setdefault(int(idx), {})[name] = torch.tensor(value)
    optimizer.load_state_dict({"state": state, "param_groups": json.loads(meta["param_groups"])})
    return int(meta["step"])


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig,
                   extra_params: list[torch.nn.Parameter] | None = None) -> torch.optim.AdamW:
    """The run's AdamW over :func:`_param_groups` (what :func:`train` builds and resumes)."""
    return torch.optim.AdamW(_param_groups(model, list(extra_params or []), cfg), lr=cfg.lr,
                             weight_decay=cfg.weight_decay)


def _sample(n: int, batch_size: int, generator: torch.Generator) -> list[int]:
    """``batch_size`` distinct indices of ``range(n)`` (with repeats only when ``n`` is smaller)."""
    if batch_size <= n:
        return torch.randperm(n, generator=generator)[:batch_size].tolist()
    return torch.randint(n, (batch_size,), generator=generator).tolist()


def train(
    model: torch.nn.Module,
    dataset: TripletSource,
    cfg: TrainConfig,
    step_fn: StepFn,
    out_path: Path | None = None,
    *,
    extra: torch.nn.Module | None = None,
    provenance: dict[str, str] | None = None,
    resume: bool = False,
    callbacks: list[Callback] | None = None,
    should_stop: ShouldStop | None = None,
) -> TrainSummary:
    """Train ``model`` in place for ``cfg.steps`` updates of ``step_fn`` on ``dataset``.

    ``extra``'s parameters (a PoseNet's, say) are optimised alongside the model's. Writes a
    checkpoint of ``model`` (and a training state for ``resume``) to ``out_path`` every
    ``cfg.checkpoint_every`` steps and at the end (nothing when ``out_path`` is None).
    ``should_stop`` is asked before each step, ``callbacks`` after it; either stops the run.
    """
    optimizer = make_optimizer(model, cfg, list(extra.parameters()) if extra is not None else None)
    start = 0
    generator = torch.Generator().manual_seed(cfg.seed)
    if resume and out_path is not None and _state_path(out_path).exists():
        from models.checkpoint import load_checkpoint

        model.load_state_dict(load_checkpoint(out_path).model.state_dict())
        # the sampler and a PoseNet continue where they were: the run equals an uninterrupted one
        start = load_training_state(_state_path(out_path), optimizer, generator, extra)
    summary = TrainSummary(steps_done=start, elapsed_s=0.0)
    t0 = time.perf_counter()

    def checkpoint(step: int) -> None:
        if out_path is None:
            return
        save_checkpoint(out_path, model, {**(provenance or {}), "steps": str(step)})
        save_training_state(_state_path(out_path), optimizer, step, generator, extra)

    for step in range(start, cfg.steps):
        if should_stop is not None and should_stop():
            summary.stopped_early = True
            break
        lr = _lr_at(step, cfg)
        for group in optimizer.param_groups:
            group["lr"] = lr * group["lr_scale"]
        result = step_fn(dataset, _sample(len(dataset), cfg.batch_size, generator), optimizer, generator, cfg)
        elapsed = time.perf_counter() - t0
        summary.history.append({"step": float(step + 1), **result.terms})
        summary.steps_done = step + 1
        summary.applied_steps += int(result.updated)
        summary.skipped_steps += int(not result.updated)
        log = StepLog(step + 1, cfg.steps, result.terms, lr, elapsed, result.updated)
        stop = any([bool(cb(log)) for cb in callbacks or []])
        if (step + 1) % cfg.checkpoint_every == 0:
            checkpoint(step + 1)
        if stop or (cfg.time_budget_s is not None and elapsed > cfg.time_budget_s):
            summary.stopped_early = True
            break
    checkpoint(summary.steps_done)
    summary.elapsed_s = time.perf_counter() - t0
    return summary


def config_dict(cfg: TrainConfig) -> dict[str, str]:
    """The run's options as strings, for checkpoint provenance."""
    return {k: str(v) for k, v in asdict(cfg).items()}
