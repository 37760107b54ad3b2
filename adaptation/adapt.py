"""`adapt()`: self-supervised adaptation of a parent model to one camera, then the gate.

The one entry point behind the service worker, ``gfm adapt`` and the adaptation benchmarks
(``gfm train`` calls the same loop, :func:`adaptation.training.train`, directly):

    source  = TripletSource(clips, size, SourceConfig(pose_mode=...))   # poses, motion gate, split
    outcome = adapt(parent, source, AdaptConfig(...), callbacks=[...])  # copy, train, gate
    outcome.model, outcome.gate.passed, outcome.summary.applied_steps

The parent is never modified. With ``pose_mode=learned`` a PoseNet (ImageNet-initialised
EfficientNet-Lite0 where the optional package is installed, else a fresh ResNet-18) is
trained alongside, its translation anchored to the source's estimated metric poses; the
gate always scores parent and candidate with the source's fixed poses, never the PoseNet's.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import logging
import math
from dataclasses import dataclass, field

import torch

from adaptation.batch import TripletBatch
from adaptation.gate import GateConfig, GateResult, evaluate_gate, load_canary
from adaptation.losses import LossConfig
from adaptation.training import Callback, ShouldStop, TrainConfig, TrainSummary, self_supervised_step, train
from adaptation.triplets import PoseMode, TripletSource
from models.adapters import Adapter, AdaptMode, adapter_ready, extract_adapter, merge_lora, set_trainable
from models.checkpoint import average_state_dicts
from models.config import PoseNetConfig
from models.registry import build_model

__all__ = ["DEVICE_PATTERN", "LINEAGE_MIN_STEP_WEIGHT", "AdaptConfig", "AdaptMode", "AdapterStart", "AdaptOutcome", "adapt", "build_posenet", "lineage_step_weight", "weights_digest"]

DEVICE_PATTERN = r"auto|cpu|cuda(?::\d+)?"
"""The device names :attr:`AdaptConfig.device` takes (a full match)."""

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AdaptConfig:
    """Everything that decides an adaptation run besides its data.

    Attributes:
        train: steps, batch, AdamW + cosine schedule, clipping, seed, time budget.
        loss: the self-supervised objective.
        gate: acceptance thresholds.
        use_canary: score the shipped synthetic canary in the gate.
        device: where the training steps run: ``auto`` (CUDA when this process sees a GPU,
            e.g. a Ray task that declared one, else the CPU), ``cpu``, ``cuda`` or
            ``cuda:N``. The gate and the returned model are always on the CPU.
        mode: ``adapter`` (the default) trains only an adapter's tensors
            (:mod:`models.adapters`: a low-rank update of the decoder's deepest convolutions,
            the conv biases, the normal head's output), so the candidate is stored and served
            as a 0.9 MB adapter on its base; ``full`` trains every weight.
        adapter_lr_scale: the learning-rate multiplier of ``adapter`` mode (per-channel
            affines move less per unit of LR than kernels do; chosen by
            ``benchmarks/adapter_modes.py``).
        step_weight: the candidate is ``start + step_weight * (trained - start)`` in the
            trained tensors (1: the trained network itself). A camera's later jobs each fit
            their own chunk of road; taking ``1 / (n + 1)`` of the step after ``n`` adapted
            ancestors makes production the running mean of those fits (iterate averaging),
            so one chunk's noise moves it by a fraction. The gate scores what is returned.
    """

    train: TrainConfig
    loss: LossConfig = field(default_factory=LossConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    use_canary: bool = True
    device: str = "auto"
    mode: AdaptMode = AdaptMode.adapter
    adapter_lr_scale: float = 6.0
    step_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.mode is AdaptMode.adapter and not self.train.freeze_batchnorm:
            raise ValueError("mode adapter needs freeze_batchnorm: an adapter keeps the base's BatchNorm statistics")
        if not (self.adapter_lr_scale > 0 and math.isfinite(self.adapter_lr_scale)):
            raise ValueError(f"adapter_lr_scale must be a positive number, got {self.adapter_lr_scale}")
        if not 0 < self.step_weight <= 1:
            raise ValueError(f"step_weight must be in (0, 1], got {self.step_weight}")

    def effective_train(self) -> TrainConfig:
        """The loop's options with ``adapter`` mode's learning-rate multiplier applied."""
        if self.mode is AdaptMode.full:
            return self.train
        return dataclasses.replace(self.train, lr=self.train.lr * self.adapter_lr_scale)

    def training_device(self) -> torch.device:
        """The device ``device`` names on this machine."""
        if self.device == "auto":
            return torch.device("cuda" if torch.cuda.is_available() else "cpu")
        return torch.device(self.device)


@dataclass
class AdaptOutcome:
    """The adapted copy, what the loop did, and the gate's decision.

    Attributes:
        model: the candidate (eval mode), a plain network (an adapter's factors merged in).
        adapter: in adapter mode the candidate's adapter tensors (:func:`models.adapters.adapter_bytes`
            stores them), else None.
        posenet: the co-trained PoseNet in learned-pose mode, else None.
        summary: steps done / applied / skipped, loss history.
        gate: the gate's result (None when the source has no held-out triplets).
        source: the triplet source's report (poses, drops, split).
    """

    model: torch.nn.Module
    posenet: torch.nn.Module | None
    summary: TrainSummary
    gate: GateResult | None
    source: dict[str, object]
    adapter: dict[str, torch.Tensor] | None = None

    @property
    def changed(self) -> bool:
        """True when at least one update was applied (otherwise it is no new model)."""
        return self.summary.applied_steps > 0

    def no_model_reason(self) -> str | None:
        """Why this run leaves no model to keep (None when it has a candidate, accepted or not):
        no update applied, no held-out triplets to judge it on, or non-finite weights.
        ``gfm adapt`` and the service's worker both decide with this."""
        if not self.changed:
            return (f"no update was applied ({self.summary.skipped_steps} of {self.summary.steps_done} steps skipped: "
                    "non-finite loss or gradient)")
        if self.gate is None:
            return "no held-out triplets to gate the candidate with"
        if self.gate.metrics.get("nonfinite_tensors"):
            return "; ".join(self.gate.reasons)
        return None


def build_posenet(size: tuple[int, int]) -> torch.nn.Module:
    """The PoseNet of learned-pose mode at model ``size`` (w, h): EfficientNet-Lite0 from
    ImageNet weights when the optional package is there, else a fresh ResNet-18."""
    w, h = size
    try:
        return build_model(PoseNetConfig(encoder="effnet-lite0", height=h, width=w), pretrained=True)
    except ImportError:
        log.warning("efficientnet-lite0 ImageNet weights not installed: learned poses start from a fresh ResNet-18")
        return build_model(PoseNetConfig(encoder="resnet18", height=h, width=w))


def weights_digest(model: torch.nn.Module) -> str:
    """sha256 over the state dict's names, dtypes, shapes and bytes (not the file's metadata),
    so that two runs can be compared whatever provenance their checkpoints carry."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class AdapterStart:
    """Where an adapter-mode run on an adapter parent starts: the parent's base and its adapter
    (so the new adapter applies to the same base and continues from the parent's factors)."""

    base: torch.nn.Module
    adapter: Adapter


LINEAGE_MIN_STEP_WEIGHT = 1.0
"""The service's floor of :func:`lineage_step_weight` (``GFM_ADAPT_MIN_STEP_WEIGHT``): 1, every job
its whole step, by measurement (``benchmarks/results/adaptation-chain-running-mean/``, 3 seeds
each). Where production has converged (10 jobs on a 1000-frame low-pitched-bumpy drive) 0.5 cut
the accepted jobs worse than the production they replaced from 11 of 19 to 5 of 22 and ended as
good or better; where it has not (5 jobs on a 500-frame high-wide-potholes drive, a rig far from
the base's) 0.5 was worse in depth, gamma and the normal averaged over the chain on every seed,
ended worse on two seeds of three and accepted one job 27 % worse in depth, against none with
the whole step."""


def lineage_step_weight(adapted_ancestors: int, min_weight: float) -> float:
    """The :attr:`AdaptConfig.step_weight` of a camera's job whose parent descends from
    ``adapted_ancestors`` adaptations of that camera: ``1 / (n + 1)``, so that production is
    the running mean of the jobs' fits, but never below ``min_weight`` (in (0, 1]; 1: every job
    takes its whole step), so that a camera whose road changes still follows it.

    Example:
        >>> [lineage_step_weight(n, 0.25) for n in range(5)]
        [1.0, 0.5, 0.3333333333333333, 0.25, 0.25]
    """
    if adapted_ancestors < 0:
        raise ValueError(f"adapted_ancestors must be >= 0, got {adapted_ancestors}")
    if not 0 < min_weight <= 1:
        raise ValueError(f"min_weight must be in (0, 1], got {min_weight}")
    return max(1.0 / (adapted_ancestors + 1), min_weight)


def adapt(parent: torch.nn.Module, source: TripletSource, cfg: AdaptConfig, *,
          callbacks: list[Callback] | None = None, should_stop: ShouldStop | None = None,
          start: AdapterStart | None = None, reference: TripletBatch | None = None) -> AdaptOutcome:
    """Adapt a copy of ``parent`` on ``source``'s training triplets, then gate it on the
    held-out ones.

    Args:
        parent: a trained GfM (its BatchNorm statistics stay frozen when
            ``cfg.train.freeze_batchnorm``).
        source: the camera's triplets (:class:`adaptation.triplets.TripletSource`).
        cfg: loop, objective and gate settings.
        callbacks: after every step (progress); returning True stops the run.
        should_stop: before every step (cancellation).
        start: in adapter mode, when ``parent`` is itself an adapter on a base: that base and
            adapter (``parent`` is their merged network, what the gate compares with).
        reference: the camera's reference triplets for the gate's ``reference_photometric``
            check (:func:`adaptation.gate.reference_batch` of the held-out batches of the jobs
            that made ``parent``); None skips it.

    Returns:
        :class:`AdaptOutcome`. Deterministic given ``cfg.train.seed`` on one thread.
    """
    torch.manual_seed(cfg.train.seed)  # PoseNet init and the auto-mask's tie-breaking noise
    device = cfg.training_device()
    if cfg.mode is AdaptMode.full:
        model = copy.deepcopy(parent)
    elif start is None:
        model = adapter_ready(parent)
    else:
        model = adapter_ready(start.base, start.adapter, parent.config)
    model = model.to(device)
    set_trainable(model, cfg.mode)
    posenet = build_posenet(source.size).to(device) if source.cfg.pose_mode is PoseMode.learned else None
    # what the step starts from, for a candidate that keeps only part of it
    initial = ({n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}
               if cfg.step_weight < 1 else None)
    # L_keep's reference: the parent as it is, frozen, beside the copy being trained
    frozen = copy.deepcopy(parent).to(device).eval().requires_grad_(False) if cfg.loss.w_keep > 0 else None
    summary = train(
        model, source, cfg.effective_train(), self_supervised_step(model, cfg.loss, posenet, frozen),
        extra=posenet,
        callbacks=callbacks, should_stop=should_stop,
    )
    if initial is not None:  # in adapter mode the LoRA factors too: their product's interpolation to first order
        trained = {n: p.detach() for n, p in model.named_parameters() if n in initial}
        model.load_state_dict(average_state_dicts([initial, trained], [1 - cfg.step_weight, cfg.step_weight]),
                              strict=False)
    model = model.cpu().eval()  # the gate, the weights file and serving are on the CPU
    adapter = None
    if cfg.mode is AdaptMode.adapter:
        adapter = extract_adapter(model)
        model = merge_lora(model)
    posenet = None if posenet is None else posenet.cpu()
    gate = None
    if source.heldout:
        canary = load_canary() if cfg.use_canary else None
        gate = evaluate_gate(model, parent, source.heldout_batch(), cfg.loss, cfg.gate, canary, reference)
    return AdaptOutcome(model=model, posenet=posenet, summary=summary, gate=gate, source=source.report, adapter=adapter)
