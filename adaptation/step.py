"""One self-supervised adaptation update, shared by the CLI, the training loop and the service.

    output  = model(I_t)                                  # GfMOutput: gamma, sigmoid, normal
    sources = [(I_s, R, t) for s in (t-1, t+1)]           # the batch's fixed poses, or a PoseNet's
    terms   = compute_losses(I_t, sources, output, ...)   # adaptation.losses
    terms  += w_anchor * |t - t_fixed|                    # PoseNet: a correction of the fixed pose
    (terms += w_keep * L_keep: the frozen parent's own prediction, where the clip shows no parallax)
    terms.total.backward(); optimizer.step()              # skipped if anything is non-finite
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol

import torch

from adaptation.batch import TripletBatch
from adaptation.losses import (
    LossConfig,
    LossTerms,
    ParentView,
    PathError,
    SourceView,
    compute_depth_losses,
    compute_losses,
    depth_path_errors,
)
from models.depth_net import DepthNetOutput
from models.gfm import GfMOutput
from models.checks import GeometryInputError
from models.geometry import depth_from_gamma, pose_vec_to_matrix

__all__ = ["StepResult", "adaptation_step", "apply_update", "compute_step_losses", "losses_of", "parent_view", "photometric_maps",
           "pose_anchor_loss", "source_views", "train_mode"]


class _PoseOutput(Protocol):
    axisangle: torch.Tensor
    translation: torch.Tensor


@dataclass(frozen=True)
class StepResult:
    """What one update did.

    Attributes:
        terms: the loss terms as floats (:meth:`LossTerms.as_dict`), measured before the update.
        updated: False when the update was skipped.
        grad_norm: total gradient norm before clipping (nan when skipped before backward).
        skipped_reason: why the update was skipped, None when it was applied.
    """

    terms: dict[str, float]
    updated: bool
    grad_norm: float
    skipped_reason: str | None = None


def source_views(batch: TripletBatch, posenet: torch.nn.Module | None = None) -> list[SourceView]:
    """The two source frames with their target -> source poses.

    Without a PoseNet the poses are the batch's fixed ``poses`` (given or estimated). With
    one (learned-pose mode), ``posenet(target, source)`` (an object with ``axisangle`` and
    ``translation``, ``(B, 3)``) is a correction applied after the batch's fixed pose,
    ``P_s = R_d (R P_t + t) + t_d``, so a fresh PoseNet (outputs ~0.01) starts at the
    estimated metric poses instead of at no motion; without fixed poses it is the pose.

    Raises:
        GeometryInputError: if the batch has no poses and no PoseNet is given.
    """
    views = []
    for index, image in enumerate(batch.sources):
        if batch.poses is not None:
            R, t = batch.source_pose(index)
        elif posenet is None:
            raise GeometryInputError("poses: the batch carries no poses and no posenet was given")
        else:
            R = torch.eye(3, dtype=image.dtype, device=image.device).expand(image.shape[0], 3, 3)
            t = torch.zeros(image.shape[0], 3, dtype=image.dtype, device=image.device)
        if posenet is not None:
            pose: _PoseOutput = posenet(batch.target, image)
            R_d, t_d = pose_vec_to_matrix(pose.axisangle, pose.translation)
            R, t = R_d @ R, (R_d @ t.unsqueeze(-1)).squeeze(-1) + t_d
        views.append(SourceView(image=image, R=R, t=t))
    return views


def pose_anchor_loss(views: list[SourceView], batch: TripletBatch) -> torch.Tensor | None:
    """Mean L1 distance (m) between the views' translations and the batch's fixed metric
    poses: how far a PoseNet's correction moved them (keeps it metric and small). None when
    the batch has no poses."""
    if batch.poses is None:
        return None
    errors = [(view.t - batch.source_pose(i)[1]).abs().mean() for i, view in enumerate(views)]
    return torch.stack(errors).mean()


def parent_view(parent: torch.nn.Module, batch: TripletBatch, cfg: LossConfig) -> ParentView:
    """The frozen ``parent``'s prediction of ``batch.target`` for ``L_keep``, without a graph: its
    scale-0 sigmoid and its depth, both at the target's size.

    Raises:
        ValueError: if ``parent`` is in training mode (its BatchNorm statistics would move).
        GeometryInputError: if ``parent`` is a depth-only model (no gamma to hold).
    """
    if parent.training:
        raise ValueError("parent: L_keep needs the frozen parent in eval mode")
    with torch.no_grad():
        out = parent(batch.target)
        if isinstance(out, DepthNetOutput):
            raise GeometryInputError("w_keep: L_keep holds a GfM's gamma; a depth-only parent has none")
        size = batch.target.shape[-2:]
        gamma, sigmoid = (torch.nn.functional.interpolate(x[0], size=size, mode="bilinear", align_corners=False)
                          for x in (out.gamma, out.sigmoid))
        depth = depth_from_gamma(gamma, batch.K, out.normal, batch.camera_height, max_depth=cfg.max_depth).depth
    return ParentView(sigmoid=sigmoid, depth=depth)


def compute_step_losses(
    model: torch.nn.Module, batch: TripletBatch, cfg: LossConfig, posenet: torch.nn.Module | None = None,
    parent: torch.nn.Module | None = None,
) -> LossTerms:
    """The self-supervised objective of ``model`` on ``batch``, without any update.

    Keeps the autograd graph (``adaptation_step`` back-propagates it); wrap the call in
    ``torch.no_grad()`` to score held-out frames. Leaves the modules' train/eval mode alone.
    A depth-only baseline (output :class:`DepthNetOutput`) gets Monodepth2's objective.
    With a PoseNet, ``cfg.w_pose_anchor`` times :func:`pose_anchor_loss` is added; with a frozen
    ``parent`` (eval mode) of a GfM and ``cfg.w_keep`` above 0, ``L_keep`` to its prediction.
    """
    output = model(batch.target)
    reference = None
    if parent is not None and cfg.w_keep > 0:
        if isinstance(output, DepthNetOutput):
            raise GeometryInputError("w_keep: L_keep holds a GfM's gamma; a depth-only model has none")
        reference = parent_view(parent, batch, cfg)
    return losses_of(output, batch, cfg, posenet, reference)


def photometric_maps(output: GfMOutput, batch: TripletBatch, cfg: LossConfig) -> list[PathError]:
    """The depth-path photometric error maps of a network's ``output`` on ``batch`` with the
    batch's fixed poses, per scale (:func:`adaptation.losses.depth_path_errors`)."""
    return depth_path_errors(batch.target, source_views(batch), output.gamma, output.normal, batch.K,
                             batch.camera_height, cfg, batch.scene)


def losses_of(
    output: GfMOutput | DepthNetOutput, batch: TripletBatch, cfg: LossConfig, posenet: torch.nn.Module | None = None,
    parent: ParentView | None = None,
) -> LossTerms:
    """:func:`compute_step_losses` of a network's ``output`` on ``batch.target``, already computed
    (the gate scores the same forward it reads the road geometry from)."""
    views = source_views(batch, posenet)
    if isinstance(output, DepthNetOutput):
        terms = compute_depth_losses(
            target=batch.target,
            sources=views,
            depth=output.depth,
            disparity=output.disparity,
            K=batch.K,
            cfg=cfg,
            scene=batch.scene,
        )
    else:
        terms = compute_losses(
            target=batch.target,
            sources=views,
            gamma=output.gamma,
            sigmoid=output.sigmoid,
            normal_pred=output.normal,
            K=batch.K,
            camera_height=batch.camera_height,
            normal_ref=batch.normal_ref,
            cfg=cfg,
            scene=batch.scene,
            parent=parent,
        )
    anchor = pose_anchor_loss(views, batch) if posenet is not None else None
    if anchor is None:
        return terms
    return replace(terms, total=terms.total + cfg.w_pose_anchor * anchor, pose_anchor=float(anchor.detach()))


def train_mode(module: torch.nn.Module, freeze_batchnorm: bool) -> None:
    """``module.train()``, with BatchNorm layers kept in eval mode when ``freeze_batchnorm``."""
    module.train()
    if freeze_batchnorm:
        for m in module.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()


def adaptation_step(
    model: torch.nn.Module,
    batch: TripletBatch,
    optimizer: torch.optim.Optimizer,
    cfg: LossConfig,
    posenet: torch.nn.Module | None = None,
    max_grad_norm: float | None = None,
    freeze_batchnorm: bool = True,
    parent: torch.nn.Module | None = None,
) -> StepResult:
    """One self-supervised update of ``model`` (and of ``posenet`` if it is in ``optimizer``).

    The update is skipped, and reported as such, when the loss or the gradient norm is
    non-finite; the gradients are then cleared and no parameter changes.

    Args:
        model: a GfM (``model(image) -> GfMOutput``) or the depth-only baseline (``DepthNetOutput``).
        batch: the triplets, on the model's device.
        optimizer: optimiser over the parameters to adapt.
        cfg: loss weights and switches.
        posenet: learned-pose mode: it corrects the batch's fixed poses (:func:`source_views`),
            anchored to them by ``cfg.w_pose_anchor``.
        max_grad_norm: clip the total gradient norm to this value (None: no clipping).
        freeze_batchnorm: keep the model's BatchNorm running statistics fixed (eval mode):
            right for a model from a trained checkpoint (adaptation batches are a few
            triplets of one camera, too few to re-estimate them), wrong for a freshly
            initialised one. A PoseNet's BatchNorm always trains: it is trained in this run.
        parent: the frozen network ``model`` started from (eval mode), for ``L_keep``.

    Returns:
        :class:`StepResult`.
    """
    train_mode(model, freeze_batchnorm)
    if posenet is not None:
        train_mode(posenet, freeze_batchnorm=False)  # trained in this run: its statistics too
    terms = compute_step_losses(model, batch, cfg, posenet, parent)
    return apply_update(terms.total, optimizer, max_grad_norm, terms.as_dict())


def apply_update(total: torch.Tensor, optimizer: torch.optim.Optimizer, max_grad_norm: float | None,
                 logged: dict[str, float]) -> StepResult:
    """The one optimiser update of every training step (adaptation, base training, the baseline).

    Back-propagates the scalar ``total``, clips the gradient norm to ``max_grad_norm`` (None:
    no clipping) and steps; a non-finite loss or gradient norm skips the update with the
    gradients cleared, so no parameter changes.

    Args:
        total: ``()`` loss of this step's forward.
        optimizer: optimiser over the parameters to update.
        max_grad_norm: gradient-norm limit, or None.
        logged: the step's loss terms as floats, returned in :attr:`StepResult.terms`.
    """
    optimizer.zero_grad(set_to_none=True)
    if not torch.isfinite(total):
        return StepResult(terms=logged, updated=False, grad_norm=math.nan, skipped_reason="non-finite loss")
    total.backward()
    params = [p for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
    limit = math.inf if max_grad_norm is None else max_grad_norm
    grad_norm = float(torch.nn.utils.clip_grad_norm_(params, limit)) if params else 0.0
    if not math.isfinite(grad_norm):
        optimizer.zero_grad(set_to_none=True)
        return StepResult(terms=logged, updated=False, grad_norm=grad_norm, skipped_reason="non-finite gradient")
    optimizer.step()
    return StepResult(terms=logged, updated=True, grad_norm=grad_norm)
