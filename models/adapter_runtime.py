"""Many adapters on one base: each sample of a batch with its own adapter, in one forward.

:class:`SharedBase` wraps one base GfM without copying its weights (its convolution kernels
and the normal head's projection matrices are the base's own tensors) and swaps the layers
an adapter touches (:mod:`models.adapters`) for per-sample ones: each BatchNorm becomes
``y = x * scale[b] + shift[b]`` (the adapter's affine folded with the base's running
statistics), each biased convolution adds ``bias[b]``, the normal head uses sample ``b``'s
query, biases and output layer, and gamma uses sample ``b``'s gamma range. What sample ``b``
uses is a :class:`PreparedAdapter`, made once per adapter by :meth:`SharedBase.prepare`
(tens of kB); a forward then only stacks the batch's vectors. A forward of one adapter
equals :func:`models.adapters.merge_adapter`'s network up to float rounding (the BatchNorm is
folded: 1e-6 in gamma, tested in tests/models/test_adapters.py).

Convention:
    input ``(B, 3, H, W)`` float32 RGB in ``[0, 1]``; outputs gamma ``(B, 1, H, W)``
    (dimensionless) and normal ``(B, 3)`` (unit, camera frame, up), as
    :class:`models.runtime.GfmRuntime`.

Example:
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> shared = SharedBase(GfM(GfMConfig(encoder="effnet-lite0", width=96, height=64)).eval())
    >>> base = shared.prepare(None)
    >>> gamma, normal = shared.forward(torch.rand(2, 3, 64, 96), [base, base])
    >>> tuple(gamma.shape), tuple(normal.shape)
    ((2, 1, 64, 96), (2, 3))
"""

from __future__ import annotations

import contextvars
import copy
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from models.adapters import NORMAL_HEAD_PARAMETERS, Adapter, check_fits
from models.config import GfMConfig
from models.gamma_map import GammaRange, _signed_log_scalar, signed_log_inv
from models.gfm import GfM, check_image

__all__ = ["AdapterRuntime", "PreparedAdapter", "SharedBase"]

_BATCH: contextvars.ContextVar[dict[str, torch.Tensor]] = contextvars.ContextVar("gfm_adapter_batch")
"""The per-sample values of the forward running in this thread: key -> ``(B, ...)``."""


@dataclass(frozen=True)
class PreparedAdapter:
    """What one adapter contributes to a forward: key -> tensor (BatchNorm ``<name>.scale`` /
    ``<name>.shift``, conv ``<name>.bias``, the normal head's parameters, ``gamma.lo`` /
    ``gamma.hi``), and the config its outputs follow."""

    values: dict[str, torch.Tensor]
    config: GfMConfig

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.values.values())


class _PerSampleBatchNorm(nn.Module):
    def __init__(self, key: str) -> None:
        super().__init__()
        self.key = key

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        values = _BATCH.get()
        return torch.addcmul(values[self.key + ".shift"], x, values[self.key + ".scale"])


class _PerSampleBiasConv(nn.Module):
    def __init__(self, conv: nn.Conv2d, key: str) -> None:
        super().__init__()
        self.conv = conv
        self.key = key

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv._conv_forward(x, self.conv.weight, None) + _BATCH.get()[self.key + ".bias"]


class _PerSampleNormalHead(nn.Module):
    """:class:`models.normal_head.NormalHead` with sample ``b``'s query, biases and output layer."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.key_weight = head.pool.key.weight
        self.value_weight = head.pool.value.weight
        self.scale = head.pool.scale

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        v = _BATCH.get()
        tokens = features.flatten(2).transpose(1, 2)  # (B, N, C)
        keys = F.linear(tokens, self.key_weight) + v["normal_head.pool.key.bias"][:, None, :]
        weights = (torch.einsum("bnc,bc->bn", keys, v["normal_head.pool.query"]) * self.scale).softmax(dim=1)
        values = F.linear(tokens, self.value_weight) + v["normal_head.pool.value.bias"][:, None, :]
        pooled = (weights.unsqueeze(-1) * values).sum(dim=1)
        out = torch.einsum("bc,boc->bo", pooled, v["normal_head.fc.weight"]) + v["normal_head.fc.bias"]
        return F.normalize(out, dim=1, eps=1e-6)


class SharedBase:
    """One base network serving any number of adapters (see the module docstring).

    Args:
        base: the base GfM in eval mode; its tensors are shared, not copied, and must not change.
    """

    def __init__(self, base: GfM) -> None:
        self.base = base
        self.config = base.config
        shared_tensors = {id(t): t for t in itertools.chain(base.parameters(), base.buffers())}
        net = copy.deepcopy(base, memo=dict(shared_tensors)).eval()
        self._bn: dict[str, nn.BatchNorm2d] = {}
        self._biased: list[str] = []
        for name, module in list(base.named_modules()):
            if isinstance(module, nn.BatchNorm2d):
                self._bn[name] = module
                net.set_submodule(name, _PerSampleBatchNorm(name))
            elif isinstance(module, nn.Conv2d) and module.bias is not None:
                self._biased.append(name)
                net.set_submodule(name, _PerSampleBiasConv(net.get_submodule(name), name))
        net.normal_head = _PerSampleNormalHead(base.normal_head)
        self.net = net
        self._state = base.state_dict()

    def prepare(self, adapter: Adapter | None) -> PreparedAdapter:
        """The per-layer values of ``adapter`` (None: the base itself), ready for :meth:`forward`.

        Raises:
            models.adapters.AdapterError: the adapter was made for another architecture.
        """
        if adapter is not None:
            check_fits(adapter, self.base)
        tensors = {**self._state, **(adapter.tensors if adapter is not None else {})}
        config = adapter.config if adapter is not None else self.config
        values: dict[str, torch.Tensor] = {}
        with torch.no_grad():
            for name, bn in self._bn.items():
                scale = tensors[f"{name}.weight"] / torch.sqrt(bn.running_var + bn.eps)
                values[f"{name}.scale"] = scale.reshape(-1, 1, 1).float().contiguous()
                values[f"{name}.shift"] = (tensors[f"{name}.bias"] - bn.running_mean * scale).reshape(-1, 1, 1).float()
            for name in self._biased:
                values[f"{name}.bias"] = tensors[f"{name}.bias"].reshape(-1, 1, 1).float().contiguous()
            for name in NORMAL_HEAD_PARAMETERS:
                values[name] = tensors[name].float().contiguous()
            rng: GammaRange = config.gamma_range
            values["gamma.lo"] = torch.tensor([_signed_log_scalar(rng.min, config.alpha)]).reshape(1, 1, 1)
            values["gamma.hi"] = torch.tensor([_signed_log_scalar(rng.max, config.alpha)]).reshape(1, 1, 1)
        return PreparedAdapter(values=values, config=config)

    def forward(self, x: torch.Tensor, adapters: Sequence[PreparedAdapter]) -> tuple[torch.Tensor, torch.Tensor]:
        """Gamma ``(B, 1, H, W)`` and normal ``(B, 3)`` of ``x`` ``(B, 3, H, W)``, sample ``b``
        through ``adapters[b]`` (inference mode, channels-last, on the CPU)."""
        check_image(x)
        if len(adapters) != x.shape[0]:
            raise ValueError(f"adapters: one per sample expected, got {len(adapters)} for a batch of {x.shape[0]}")
        first = adapters[0]
        if all(a is first for a in adapters):
            batch = {k: v.unsqueeze(0).expand(x.shape[0], *v.shape) for k, v in first.values.items()}
        else:
            batch = {k: torch.stack([a.values[k] for a in adapters]) for k in first.values}
        token = _BATCH.set(batch)
        try:
            with torch.inference_mode():
                x = x.contiguous(memory_format=torch.channels_last)
                features = self.net.encoder(x)
                logits = self.net.decoder.logits(features, 1)[0]
                lo, hi = batch["gamma.lo"], batch["gamma.hi"]
                gamma = signed_log_inv(lo + (hi - lo) * torch.sigmoid(logits), self.config.alpha)
                normal = self.net.normal_head(features[-1])
        finally:
            _BATCH.reset(token)
        return gamma.float(), normal.float()


class AdapterRuntime:
    """A :class:`models.runtime.GfmRuntime` of one adapter on a :class:`SharedBase`.

    Runtimes of the same ``shared`` base can run as one mixed batch: :meth:`forward_mixed`.
    """

    name = "torch-adapter"
    fixed_size = None

    def __init__(self, shared: SharedBase, prepared: PreparedAdapter) -> None:
        self.shared = shared
        self.prepared = prepared
        self.config = prepared.config

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.shared.forward(x, [self.prepared] * x.shape[0])


@dataclass(frozen=True)
class MixedBatchRuntime:
    """A :class:`models.runtime.GfmRuntime` for one batch whose sample ``b`` runs
    ``runtimes[b]`` (all on one :class:`SharedBase`): what the service's micro-batcher hands
    :func:`models.predict.predict_batch` for requests of different cameras."""

    runtimes: tuple[AdapterRuntime, ...]
    name = "torch-adapter"
    fixed_size = None

    @property
    def config(self) -> GfMConfig:
        return self.runtimes[0].shared.config

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        shared = self.runtimes[0].shared
        if any(r.shared is not shared for r in self.runtimes) or len(self.runtimes) != x.shape[0]:
            raise ValueError("a mixed batch needs one runtime per sample, all on one shared base")
        return shared.forward(x, [r.prepared for r in self.runtimes])
