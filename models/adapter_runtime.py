"""Many adapters on one base: each sample of a batch with its own adapter, in one forward.

:class:`SharedBase` wraps one base GfM without copying its weights (every kernel, BatchNorm
and projection matrix is the base's own tensor) and swaps the layers an adapter touches
(:mod:`models.adapters`) for per-sample ones: each biased convolution adds sample ``b``'s
bias, each LoRA target adds ``conv(x_b, B_b A_b)`` (as ``B_b (A_b * x_b)``: the rank-32 path,
one grouped convolution for a batch of different adapters), the normal head uses sample
``b``'s query, biases and output layer, and gamma uses sample ``b``'s gamma range. What
sample ``b`` uses is a :class:`PreparedAdapter`, made once per adapter by
:meth:`SharedBase.prepare` (0.87 MB); a forward then only stacks the batch's tensors. A
forward of one adapter equals :func:`models.adapters.merge_adapter`'s network up to float
rounding (the low-rank path is not folded into the kernel: about 1e-6 in gamma, tested in
tests/models/test_adapters.py).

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import torch
import torch.nn.functional as F
from torch import nn

from models.adapters import LORA_RANK, LORA_TARGETS, NORMAL_HEAD_PARAMETERS, Adapter, check_fits, shapes_of
from models.config import GfMConfig
from models.gamma_map import GammaRange, _signed_log_scalar, signed_log_inv
from models.gfm import GfM, check_image

__all__ = ["AdapterGraph", "AdapterRuntime", "MixedBatchRuntime", "PreparedAdapter", "SharedBase"]

_BATCH: contextvars.ContextVar[_Batch] = contextvars.ContextVar("gfm_adapter_batch")
"""The per-sample values of the forward running in this thread."""


@dataclass(frozen=True)
class _Batch:
    values: dict[str, torch.Tensor]  # key -> (B, ...)
    same: bool  # every sample has the same adapter (the common case: no grouped convolution)


@dataclass(frozen=True)
class PreparedAdapter:
    """What one adapter contributes to a forward: key -> tensor (conv ``<name>.bias``, LoRA
    ``<name>.lora_a`` / ``<name>.lora_b``, the normal head's parameters, ``gamma.lo`` /
    ``gamma.hi``), and the config its outputs follow."""

    values: dict[str, torch.Tensor]
    config: GfMConfig

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.values.values())


class _PerSampleConv(nn.Module):
    """A biased convolution with sample ``b``'s bias, and for a LoRA target sample ``b``'s
    low-rank update ``B_b (A_b * x_b)`` added."""

    def __init__(self, conv: nn.Conv2d, key: str, lora: bool) -> None:
        super().__init__()
        self.conv = conv
        self.key = key
        self.lora = lora

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = _BATCH.get()
        v = batch.values
        out = self.conv._conv_forward(x, self.conv.weight, None) + v[self.key + ".bias"]
        if not self.lora:
            return out
        a, b = v[self.key + ".lora_a"], v[self.key + ".lora_b"]  # (B, r, C, kh, kw), (B, O, r)
        if batch.same:
            low = self.conv._conv_forward(x, a[0], None)
            return out + F.conv2d(low, b[0][:, :, None, None])
        n, c, h, w = x.shape
        conv = self.conv
        if conv.padding_mode != "zeros":
            x = F.pad(x, conv._reversed_padding_repeated_twice, mode=conv.padding_mode)
            padding: object = 0
        else:
            padding = conv.padding
        low = F.conv2d(x.reshape(1, n * c, *x.shape[-2:]), a.reshape(n * LORA_RANK, *a.shape[2:]), None,
                       conv.stride, padding, conv.dilation, groups=n)
        low = low.reshape(n, LORA_RANK, *low.shape[-2:])
        return out + torch.einsum("brhw,bor->bohw", low, b)


class _PerSampleNormalHead(nn.Module):
    """:class:`models.normal_head.NormalHead` with sample ``b``'s query, biases and output layer."""

    def __init__(self, head: nn.Module) -> None:
        super().__init__()
        self.key_weight = head.pool.key.weight
        self.value_weight = head.pool.value.weight
        self.scale = head.pool.scale

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        v = _BATCH.get().values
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
        self._biased: list[str] = []
        for name, module in list(base.named_modules()):
            if isinstance(module, nn.Conv2d) and module.bias is not None:
                self._biased.append(name)
                net.set_submodule(name, _PerSampleConv(net.get_submodule(name), name, lora=name in LORA_TARGETS))
        missing = [t for t in LORA_TARGETS if t not in self._biased]
        if missing:
            raise ValueError(f"base: no biased convolution {missing[0]!r} to adapt")
        net.normal_head = _PerSampleNormalHead(base.normal_head)
        self.net = net
        self.graph: AdapterGraph | None = None  # set once the base's ONNX export is loaded
        self._state = base.state_dict()
        self._shapes = shapes_of(base)

    def prepare(self, adapter: Adapter | None) -> PreparedAdapter:
        """The per-layer values of ``adapter`` (None: the base itself), ready for :meth:`forward`.

        Raises:
            models.adapters.AdapterError: the adapter was made for another architecture.
        """
        if adapter is not None:
            check_fits(adapter, self.config, self._shapes)
        tensors = {**self._state, **(adapter.tensors if adapter is not None else {})}
        config = adapter.config if adapter is not None else self.config
        values: dict[str, torch.Tensor] = {}
        with torch.no_grad():
            for target in LORA_TARGETS:
                if adapter is None:  # the base itself: a zero update
                    conv = self.base.get_submodule(target)
                    a = torch.zeros(LORA_RANK, conv.in_channels // conv.groups, *conv.kernel_size)
                    b = torch.zeros(conv.out_channels, LORA_RANK)
                else:
                    a, b = adapter.tensors[f"{target}.lora_a"], adapter.tensors[f"{target}.lora_b"]
                values[f"{target}.lora_a"], values[f"{target}.lora_b"] = a.float().contiguous(), b.float().contiguous()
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
        through ``adapters[b]`` (inference mode, on the CPU): on :attr:`graph` where one is set
        and ``x`` has its size, else on torch (channels-last)."""
        check_image(x)
        if len(adapters) != x.shape[0]:
            raise ValueError(f"adapters: one per sample expected, got {len(adapters)} for a batch of {x.shape[0]}")
        graph = self.graph
        if graph is not None and tuple(x.shape[-2:]) == (graph.fixed_size[1], graph.fixed_size[0]):
            return _by_adapter(x, adapters, graph.forward)
        first = adapters[0]
        same = all(a is first for a in adapters)
        if same:
            values = {k: v.unsqueeze(0).expand(x.shape[0], *v.shape) for k, v in first.values.items()}
        else:
            values = {k: torch.stack([a.values[k] for a in adapters]) for k in first.values}
        with torch.inference_mode():
            gamma, normal = self.forward_values(x.contiguous(memory_format=torch.channels_last), values, same)
        return gamma.float(), normal.float()

    def forward_values(self, x: torch.Tensor, values: dict[str, torch.Tensor],
                       same: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """The forward with the per-sample ``values`` (key -> ``(B, ...)``; ``same``: one adapter
        for every sample) of :meth:`PreparedAdapter.values`: what the ONNX export traces."""
        token = _BATCH.set(_Batch(values, same=same))
        try:
            features = self.net.encoder(x)
            logits = self.net.decoder.logits(features, 1)[0]
            lo, hi = values["gamma.lo"], values["gamma.hi"]
            gamma = signed_log_inv(lo + (hi - lo) * torch.sigmoid(logits), self.config.alpha)
            return gamma, self.net.normal_head(features[-1])
        finally:
            _BATCH.reset(token)


class AdapterGraph(Protocol):
    """A compiled forward of a :class:`SharedBase` at one input size, the adapter's values as
    inputs (:class:`models.onnx_adapters.OnnxSharedBase`)."""

    fixed_size: tuple[int, int]

    def forward(self, x: torch.Tensor, adapter: PreparedAdapter) -> tuple[torch.Tensor, torch.Tensor]: ...


def _by_adapter(x: torch.Tensor, adapters: Sequence[PreparedAdapter],
                run: Callable[[torch.Tensor, PreparedAdapter], tuple[torch.Tensor, torch.Tensor]]
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """``run`` once per distinct adapter on its samples, the answers put back in batch order."""
    groups: dict[int, list[int]] = {}
    for i, a in enumerate(adapters):
        groups.setdefault(id(a), []).append(i)
    if len(groups) == 1:
        return run(x, adapters[0])
    gamma = torch.empty(x.shape[0], 1, *x.shape[-2:])
    normal = torch.empty(x.shape[0], 3)
    for rows in groups.values():
        g, n = run(x[rows], adapters[rows[0]])
        gamma[rows], normal[rows] = g, n
    return gamma, normal


class AdapterRuntime:
    """A :class:`models.runtime.GfmRuntime` of one adapter on a :class:`SharedBase`.

    Runtimes of the same ``shared`` base can run as one mixed batch: :meth:`forward_mixed`.
    """

    fixed_size = None

    def __init__(self, shared: SharedBase, prepared: PreparedAdapter) -> None:
        self.shared = shared
        self.prepared = prepared
        self.config = prepared.config

    @property
    def name(self) -> str:
        """``onnx-adapter`` once the base's graph is loaded (at its size), else ``torch-adapter``."""
        return "torch-adapter" if self.shared.graph is None else "onnx-adapter"

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.shared.forward(x, [self.prepared] * x.shape[0])


@dataclass(frozen=True)
class MixedBatchRuntime:
    """A :class:`models.runtime.GfmRuntime` for one batch whose sample ``b`` runs
    ``runtimes[b]`` (all on one :class:`SharedBase`): what the service's micro-batcher hands
    :func:`models.predict.predict_batch` for requests of different cameras."""

    runtimes: tuple[AdapterRuntime, ...]
    fixed_size = None

    @property
    def name(self) -> str:
        return self.runtimes[0].name

    @property
    def config(self) -> GfMConfig:
        return self.runtimes[0].shared.config

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        shared = self.runtimes[0].shared
        if any(r.shared is not shared for r in self.runtimes) or len(self.runtimes) != x.shape[0]:
            raise ValueError("a mixed batch needs one runtime per sample, all on one shared base")
        return shared.forward(x, [r.prepared for r in self.runtimes])
