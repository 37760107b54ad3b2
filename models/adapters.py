"""Adapter versions: the few parameters a camera's adaptation changes, on top of a shared base.

The parametrisation (``"decoder-lora"``, chosen by measurement on KITTI 04 and the held-out
synthetic domains: ``benchmarks/adaptation_benchmark.py``, docs/BENCHMARKS.md):

- a rank-:data:`LORA_RANK` update ``W + B A`` of the decoder's two deepest convolutions
  (:data:`LORA_TARGETS`, stride 32 -> 16: where adapting the full decoder gained most);
- every convolution's bias (the decoder's);
- the normal head's query, the biases of its key and value projections and its output layer.

BatchNorm statistics and affines, the encoder's kernels and the rest of the decoder stay the
base's. For the shipped EfficientNet-Lite0 GfM that is 219 k of its 5.4 M parameters: an
adapter file of 0.88 MB against 21.8 MB for the whole network. Training one touches nothing
in the encoder, so a step needs no gradient through it.

A network is *adapter-ready* once :func:`attach_lora` has given its target convolutions the
factors ``<conv>.lora_a`` ``(r, C, kh, kw)`` and ``<conv>.lora_b`` ``(O, r)`` (a forward hook
adds ``conv(x, B A)``; ``B`` starts at 0, so the network is unchanged); :func:`extract_adapter`
reads an adapter off it and :func:`merge_lora` folds the factors into the kernels, leaving a
plain network. :func:`merge_adapter` rebuilds the whole network from a base and an adapter
file; :mod:`models.adapter_runtime` serves many adapters on one base without merging.

File layout: a gfm checkpoint (:mod:`models.checkpoint`) holding only the adapter's tensors
(float32), whose header metadata has an ``adapter`` entry ``{"format": "gfm-adapter/1",
"base_sha256": ..., "parametrisation": "decoder-lora", "rank": 32}`` beside the adapted
network's config (the camera's gamma range may differ from the base's) and provenance.
``load_checkpoint`` refuses such a file rather than building half a network.

Example:
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> base = GfM(GfMConfig(encoder="effnet-lite0", width=96, height=64)).eval()
    >>> tuned = perturbed(base, seed=0)
    >>> blob = adapter_bytes(extract_adapter(tuned), tuned.config, base_sha256="ab" * 32, provenance={})
    >>> adapter = load_adapter(blob)
    >>> adapter.base_sha256 == "ab" * 32, sorted(adapter.tensors) == sorted(adapter_names(base))
    (True, True)
    >>> merged = merge_adapter(base, adapter)
    >>> x = torch.rand(1, 3, 64, 96)
    >>> bool(torch.allclose(merged(x).gamma[0], merge_lora(tuned)(x).gamma[0], atol=1e-5))
    True
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import safetensors
import safetensors.torch
import torch
import torch.nn.functional as F
from torch import nn

from models.checkpoint import (
    CheckpointError,
    CorruptCheckpointError,
    NonFiniteWeightsError,
    Source,
    adapter_file_bytes,
    load_checkpoint,
    read_checkpoint_meta,
)
from models.config import ConfigError, GfMConfig, config_from_dict
from models.gfm import GfM

__all__ = ["ADAPTER_FORMAT", "LORA_RANK", "LORA_TARGETS", "PARAMETRISATION", "AdaptMode", "Adapter", "AdapterError",
           "adapter_bytes", "adapter_names", "adapter_names_for", "adapter_ready", "attach_lora", "check_fits", "extract_adapter", "is_adapter", "load_adapter",
           "load_network", "lora_delta", "merge_adapter", "merge_lora", "perturbed", "set_trainable"]

ADAPTER_FORMAT = "gfm-adapter/1"
PARAMETRISATION = "decoder-lora"
LORA_RANK = 32
LORA_TARGETS = ("decoder.up.0.0", "decoder.fuse.0.0")
"""The convolutions an adapter updates at low rank: the decoder's first level (bottleneck ->
stride 16), 1.6 M of the decoder's 2.2 M weights."""
NORMAL_HEAD_PARAMETERS = ("normal_head.pool.query", "normal_head.pool.key.bias", "normal_head.pool.value.bias",
                          "normal_head.fc.weight", "normal_head.fc.bias")
"""The normal head's share of an adapter (its 320x320 key and value matrices stay the base's)."""
_SHA256 = re.compile(r"[0-9a-f]{64}")


class AdaptMode(str, Enum):
    """What an adaptation trains: the adapter's parameters, or the whole network."""

    adapter = "adapter"
    full = "full"


class AdapterError(CheckpointError):
    """An adapter file is malformed, or does not fit the base it is applied to."""


def _biased_convs(model: nn.Module) -> list[str]:
    return [name for name, m in model.named_modules() if isinstance(m, nn.Conv2d) and m.bias is not None]


def adapter_names(model: nn.Module) -> tuple[str, ...]:
    """The names of an adapter's tensors for ``model`` (a GfM): conv biases, the normal head's
    share, then each target's ``lora_a`` and ``lora_b``."""
    state = model.state_dict()
    names = [f"{c}.bias" for c in _biased_convs(model)]
    names += [n for n in NORMAL_HEAD_PARAMETERS if n in state]
    names += [f"{t}.{f}" for t in LORA_TARGETS for f in ("lora_a", "lora_b")]
    return tuple(names)


@functools.lru_cache(maxsize=8)
def _names_for(config_json: str) -> tuple[str, ...]:
    return adapter_names(GfM(GfMConfig.from_dict(json.loads(config_json))))


def adapter_names_for(config: GfMConfig) -> tuple[str, ...]:
    """:func:`adapter_names` of any network of ``config``'s architecture (built once per config)."""
    return _names_for(json.dumps(config.to_dict(), sort_keys=True))


def expected_shapes(base_shapes: dict[str, tuple[int, ...]], names: tuple[str, ...]) -> dict[str, tuple[int, ...]]:
    """Each adapter tensor's shape for a base with ``base_shapes`` (name -> shape of its state)."""
    out = {}
    for name in names:
        if name.endswith(".lora_a"):
            o, c, kh, kw = base_shapes[name[: -len("lora_a")] + "weight"]
            out[name] = (LORA_RANK, c, kh, kw)
        elif name.endswith(".lora_b"):
            out[name] = (base_shapes[name[: -len("lora_b")] + "weight"][0], LORA_RANK)
        else:
            out[name] = tuple(base_shapes[name])
    return out


def lora_delta(lora_a: torch.Tensor, lora_b: torch.Tensor) -> torch.Tensor:
    """The kernel update ``B A`` ``(O, C, kh, kw)`` of factors ``A`` ``(r, C, kh, kw)``, ``B`` ``(O, r)``."""
    return (lora_b @ lora_a.flatten(1)).reshape(lora_b.shape[0], *lora_a.shape[1:])


def _lora_hook(conv: nn.Conv2d, inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> torch.Tensor:
    low = conv._conv_forward(inputs[0], conv.lora_a, None)  # (B, r, H', W'): the same padding and stride
    return output + F.conv2d(low, conv.lora_b[:, :, None, None])


def attach_lora(model: GfM, init: dict[str, torch.Tensor] | None = None, rank: int = LORA_RANK) -> GfM:
    """Give ``model``'s :data:`LORA_TARGETS` their factors, in place, and return it: ``init``'s
    (an adapter's tensors), else ``A`` Kaiming-uniform and ``B`` zero (the network unchanged)."""
    for target in LORA_TARGETS:
        conv = model.get_submodule(target)
        if hasattr(conv, "lora_a"):
            raise ValueError(f"{target}: already has LoRA factors")
        a = torch.empty(rank, conv.in_channels // conv.groups, *conv.kernel_size)
        nn.init.kaiming_uniform_(a, a=5 ** 0.5)
        b = torch.zeros(conv.out_channels, rank)
        if init is not None:
            a, b = init[f"{target}.lora_a"].clone(), init[f"{target}.lora_b"].clone()
        device = conv.weight.device
        conv.register_parameter("lora_a", nn.Parameter(a.to(device)))
        conv.register_parameter("lora_b", nn.Parameter(b.to(device)))
        conv.register_forward_hook(_lora_hook)
    return model


def merge_lora(model: GfM) -> GfM:
    """Fold the factors :func:`attach_lora` gave ``model`` into its kernels, in place (``W + B
    A``), and drop them: a plain network again. Returns ``model``."""
    with torch.no_grad():
        for target in LORA_TARGETS:
            conv = model.get_submodule(target)
            if not hasattr(conv, "lora_a"):
                continue
            conv.weight.add_(lora_delta(conv.lora_a, conv.lora_b))
            for key in [k for k, hook in conv._forward_hooks.items() if hook is _lora_hook]:
                del conv._forward_hooks[key]
            del conv.lora_a, conv.lora_b
    return model


def adapter_ready(base: GfM, adapter: Adapter | None = None, config: GfMConfig | None = None) -> GfM:
    """A new adapter-ready network to train: ``base``'s weights under ``config`` (default the
    base's; a camera's gamma range, say), starting from ``adapter``'s tensors when given (an
    adapter version adapted again: its factors go on training on the same base), else from the
    base itself (fresh factors, the network unchanged)."""
    model = GfM(config or base.config)
    state = dict(base.state_dict())
    if adapter is not None:
        check_fits(adapter, base.config, shapes_of(base))
        state |= {n: t for n, t in adapter.tensors.items() if not n.endswith((".lora_a", ".lora_b"))}
    model.load_state_dict(state, strict=True)
    return attach_lora(model.eval(), init=None if adapter is None else adapter.tensors)


def extract_adapter(model: GfM) -> dict[str, torch.Tensor]:
    """An adapter-ready ``model``'s adapter tensors (float32 copies, :func:`adapter_names` order)."""
    state = model.state_dict()
    missing = [n for n in adapter_names(model) if n not in state]
    if missing:
        raise AdapterError(f"model: not adapter-ready (no {missing[0]!r}): attach_lora first")
    return {n: state[n].detach().float().cpu().clone() for n in adapter_names(model)}


def set_trainable(model: nn.Module, mode: AdaptMode) -> int:
    """Let the optimiser move only what ``mode`` trains (``requires_grad``): an adapter-ready
    network's adapter tensors, or every parameter; returns how many values that is."""
    wanted = set(adapter_names(model)) if mode is AdaptMode.adapter else None
    count = 0
    for name, p in model.named_parameters():
        p.requires_grad_(wanted is None or name in wanted)
        count += p.numel() if p.requires_grad else 0
    return count


@dataclass(frozen=True)
class Adapter:
    """An adapter read from its file.

    Attributes:
        tensors: :func:`adapter_names` of its base -> float32 tensor.
        base_sha256: sha256 of the base checkpoint's bytes (a registry version's ``sha256``).
        config: the adapted network's config (the base's, perhaps with another gamma range).
        provenance: what the file records about how it was made.
    """

    tensors: dict[str, torch.Tensor]
    base_sha256: str
    config: GfMConfig
    provenance: dict[str, Any]

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.tensors.values())


def adapter_bytes(tensors: dict[str, torch.Tensor], config: GfMConfig, base_sha256: str,
                  provenance: dict[str, Any]) -> bytes:
    """The adapter file of ``tensors`` (:func:`extract_adapter`) for a network of ``config`` on
    the base whose checkpoint bytes hash to ``base_sha256``; identical inputs, identical bytes."""
    if not _SHA256.fullmatch(base_sha256):
        raise AdapterError(f"base_sha256: expected 64 lowercase hex digits, got {base_sha256!r}")
    header = {"format": ADAPTER_FORMAT, "base_sha256": base_sha256, "parametrisation": PARAMETRISATION,
              "rank": LORA_RANK}
    return adapter_file_bytes(config, tensors, provenance, header)


def is_adapter(source: Source) -> bool:
    """True when ``source`` (path or bytes) is a gfm adapter file (reads the header only).

    Raises:
        CheckpointError: not a readable gfm checkpoint of either kind.
    """
    return read_checkpoint_meta(source).adapter is not None


def load_adapter(source: Source) -> Adapter:
    """Read and check an adapter file (path or bytes).

    Raises:
        AdapterError: not an adapter, an unknown format, parametrisation or rank, a bad base
            digest, or a config that is not a GfM's.
        CorruptCheckpointError / NonFiniteWeightsError: unreadable or non-finite tensors.
    """
    data = bytes(source) if isinstance(source, (bytes, bytearray, memoryview)) else Path(source).read_bytes()
    meta = read_checkpoint_meta(data)
    header = meta.adapter
    if header is None:
        raise AdapterError("adapter: the file is a whole network, not an adapter")
    if header.get("format") != ADAPTER_FORMAT:
        raise AdapterError(f"adapter: format {header.get('format')!r}, expected {ADAPTER_FORMAT!r}")
    if header.get("parametrisation") != PARAMETRISATION or header.get("rank") != LORA_RANK:
        raise AdapterError(f"adapter: parametrisation {header.get('parametrisation')!r} rank {header.get('rank')!r}, "
                           f"this build serves {PARAMETRISATION!r} rank {LORA_RANK}")
    base = header.get("base_sha256")
    if not isinstance(base, str) or not _SHA256.fullmatch(base):
        raise AdapterError(f"adapter: base_sha256 {base!r} is not a sha256 hex digest")
    try:
        config = config_from_dict(meta.architecture, meta.config)
    except ConfigError as e:
        raise AdapterError(f"adapter: {e}") from e
    if not isinstance(config, GfMConfig):
        raise AdapterError(f"adapter: architecture {meta.architecture!r}; adapters exist for GfM networks only")
    try:
        tensors = safetensors.torch.load(data)
    except (safetensors.SafetensorError, ValueError, RuntimeError) as e:
        raise CorruptCheckpointError(f"adapter: corrupt tensor data ({e})") from e
    for name, t in tensors.items():
        if not t.is_floating_point():
            raise AdapterError(f"adapter: {name!r} has dtype {t.dtype}, expected float32")
        if not bool(torch.isfinite(t).all()):
            raise NonFiniteWeightsError(f"adapter: {name!r} contains inf or NaN")
    return Adapter(tensors={k: v.float() for k, v in tensors.items()}, base_sha256=base, config=config,
                   provenance=dict(meta.provenance))


def check_fits(adapter: Adapter, config: GfMConfig, base_shapes: dict[str, tuple[int, ...]]) -> None:
    """Raise :class:`AdapterError` unless ``adapter`` was made for a base of ``config`` whose
    tensors have ``base_shapes`` (a model's state, or a checkpoint header's:
    :func:`models.checkpoint.read_tensor_shapes`): the same config but for the gamma range,
    and exactly the base's adapter tensors with their shapes."""
    same = dataclasses.replace(adapter.config, gamma_min=config.gamma_min, gamma_max=config.gamma_max)
    if same != config:
        raise AdapterError(f"adapter: made for {adapter.config.to_dict()}, the base is {config.to_dict()}")
    names = adapter_names_for(config)
    if set(adapter.tensors) != set(names):
        odd = sorted(set(adapter.tensors) ^ set(names))
        raise AdapterError(f"adapter: its tensors are not the base's adapter tensors ({odd[:3]} ...)")
    for name, want in expected_shapes(base_shapes, names).items():
        if tuple(adapter.tensors[name].shape) != want:
            raise AdapterError(f"adapter: {name!r} has shape {tuple(adapter.tensors[name].shape)}, the base's is {want}")


def shapes_of(model: nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def merge_adapter(base: GfM, adapter: Adapter) -> GfM:
    """The whole adapted network: ``base``'s weights with ``adapter``'s applied (a new plain
    model, eval mode; ``base`` is not changed)."""
    check_fits(adapter, base.config, shapes_of(base))
    merged = GfM(adapter.config)
    state = dict(base.state_dict())
    for name, t in adapter.tensors.items():
        if not name.endswith((".lora_a", ".lora_b")):
            state[name] = t
    for target in LORA_TARGETS:
        state[f"{target}.weight"] = state[f"{target}.weight"] + lora_delta(adapter.tensors[f"{target}.lora_a"],
                                                                           adapter.tensors[f"{target}.lora_b"])
    merged.load_state_dict(state, strict=True)
    return merged.eval()


def load_network(source: Source, base: Source | None = None) -> nn.Module:
    """The network a file holds: a checkpoint's, or an adapter's merged onto ``base`` (whose
    bytes must hash to the sha256 the adapter names).

    Raises:
        AdapterError: an adapter without a base, or with a base it was not made on.
        CheckpointError: either file unreadable or inconsistent.
    """
    if not is_adapter(source):
        return load_checkpoint(source).model
    adapter = load_adapter(source)
    if base is None:
        raise AdapterError(f"adapter: made on the base checkpoint with sha256 {adapter.base_sha256}; give that base")
    data = bytes(base) if isinstance(base, (bytes, bytearray, memoryview)) else Path(base).read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != adapter.base_sha256:
        raise AdapterError(f"adapter: made on the base with sha256 {adapter.base_sha256}, but the base given hashes to "
                           f"{digest}")
    base_model = load_checkpoint(data).model
    if not isinstance(base_model, GfM):
        raise AdapterError(f"adapter: the base holds a {type(base_model).__name__}, not a GfM network")
    return merge_adapter(base_model, adapter)


def perturbed(model: GfM, seed: int, scale: float = 0.02) -> GfM:
    """An adapter-ready copy of ``model`` with every adapter tensor set from seeded noise of
    ``scale`` (the biases and head moved by it, the factors drawn with it): a stand-in for an
    adapted camera in tests and benchmarks, with an adapter's shape and cost but no training."""
    out = adapter_ready(model)
    g = torch.Generator().manual_seed(seed)
    names = set(adapter_names(out))
    with torch.no_grad():
        for name, p in out.named_parameters():
            if name in names:
                noise = torch.randn(p.shape, generator=g)
                if name.endswith(".lora_a"):
                    p.copy_(noise / p[0].numel() ** 0.5)
                else:
                    p.add_(scale * noise)
    return out
