"""Adapter versions: the few parameters a camera's adaptation changes, on top of a shared base.

The parametrisation (``"affine"``, chosen by ``benchmarks/adapter_modes.py``, figures in
docs/BENCHMARKS.md): every BatchNorm's affine ``weight`` and ``bias`` (the base's running
statistics stay: adaptation freezes them), every convolution's bias, and the normal head's
query, the biases of its key and value projections and its output layer. For the shipped
EfficientNet-Lite0 GfM that is 42,375 of its 5.4 M parameters, 170 kB in float32, against
21.8 MB for the whole network. Everything else stays the base's, so a service holds each
base once and applies each camera's adapter at run time (:mod:`models.adapter_runtime`),
and :func:`merge_adapter` rebuilds the whole network whenever a file is wanted.

File layout: a gfm checkpoint (:mod:`models.checkpoint`) that holds only the adapter's
tensors (float32), whose header metadata has an ``adapter`` entry
``{"format": "gfm-adapter/1", "base_sha256": ..., "parametrisation": "affine"}`` beside the
adapted network's config (the camera's gamma range may differ from the base's) and
provenance. ``load_checkpoint`` refuses such a file with
:class:`~models.checkpoint.AdapterCheckpointError` rather than building half a network.

Example:
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> base = GfM(GfMConfig(encoder="effnet-lite0", width=64, height=32)).eval()
    >>> tuned = GfM(base.config).eval(); _ = tuned.load_state_dict(base.state_dict())
    >>> _ = torch.nn.init.constant_(tuned.encoder._bn0.bias, 0.5)
    >>> blob = adapter_bytes(tuned, base_sha256="ab" * 32, provenance={})
    >>> adapter = load_adapter(blob)
    >>> adapter.base_sha256 == "ab" * 32, len(adapter.tensors) == len(adapter_parameter_names(base))
    (True, True)
    >>> merged = merge_adapter(base, adapter)
    >>> bool(torch.equal(merged.encoder._bn0.bias, tuned.encoder._bn0.bias))
    True
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import safetensors
import safetensors.torch
import torch
from torch import nn

from models.checkpoint import (
    ArchitectureMismatchError,
    load_checkpoint,
    CheckpointError,
    CorruptCheckpointError,
    NonFiniteWeightsError,
    Source,
    checkpoint_bytes,
    read_checkpoint_meta,
)
from models.config import ConfigError, GfMConfig, config_from_dict
from models.gfm import GfM

__all__ = ["ADAPTER_FORMAT", "PARAMETRISATION", "AdaptMode", "Adapter", "AdapterError", "adapter_bytes",
           "adapter_parameter_names", "is_adapter", "load_adapter", "load_network", "merge_adapter", "set_trainable"]

ADAPTER_FORMAT = "gfm-adapter/1"
PARAMETRISATION = "affine"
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


def adapter_parameter_names(model: nn.Module) -> frozenset[str]:
    """State-dict names of the parameters an adapter of ``model`` holds (see the module docstring)."""
    names: set[str] = set()
    for prefix, module in model.named_modules():
        if isinstance(module, nn.BatchNorm2d) and module.affine:
            names |= {f"{prefix}.weight", f"{prefix}.bias"}
        elif isinstance(module, nn.Conv2d) and module.bias is not None:
            names.add(f"{prefix}.bias")
    state = model.state_dict()
    names |= {n for n in NORMAL_HEAD_PARAMETERS if n in state}
    return frozenset(names)


def set_trainable(model: nn.Module, mode: AdaptMode) -> int:
    """Let the optimiser move only what ``mode`` trains (``requires_grad``); returns how many
    parameter values that is."""
    wanted = adapter_parameter_names(model) if mode is AdaptMode.adapter else None
    count = 0
    for name, p in model.named_parameters():
        p.requires_grad_(wanted is None or name in wanted)
        count += p.numel() if p.requires_grad else 0
    return count


@dataclass(frozen=True)
class Adapter:
    """An adapter read from its file.

    Attributes:
        tensors: name -> float32 tensor, a subset of :func:`adapter_parameter_names` of its base.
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


def adapter_bytes(model: GfM, base_sha256: str, provenance: dict[str, Any]) -> bytes:
    """The adapter file of ``model`` (trained in :attr:`AdaptMode.adapter` from the base whose
    checkpoint bytes hash to ``base_sha256``); identical inputs give identical bytes."""
    if not _SHA256.fullmatch(base_sha256):
        raise AdapterError(f"base_sha256: expected 64 lowercase hex digits, got {base_sha256!r}")
    header = {"format": ADAPTER_FORMAT, "base_sha256": base_sha256, "parametrisation": PARAMETRISATION}
    return checkpoint_bytes(model, provenance, torch.float32, adapter=header, only=adapter_parameter_names(model))


def is_adapter(source: Source) -> bool:
    """True when ``source`` (path or bytes) is a gfm adapter file (reads the header only).

    Raises:
        CheckpointError: not a readable gfm checkpoint of either kind.
    """
    return read_checkpoint_meta(source).adapter is not None


def load_adapter(source: Source) -> Adapter:
    """Read and check an adapter file (path or bytes).

    Raises:
        AdapterError: not an adapter, an unknown format or parametrisation, a bad base digest,
            or a config that is not a GfM's.
        CorruptCheckpointError / NonFiniteWeightsError: unreadable or non-finite tensors.
    """
    data = bytes(source) if isinstance(source, (bytes, bytearray, memoryview)) else Path(source).read_bytes()
    meta = read_checkpoint_meta(data)
    header = meta.adapter
    if header is None:
        raise AdapterError("adapter: the file is a whole network, not an adapter")
    if header.get("format") != ADAPTER_FORMAT:
        raise AdapterError(f"adapter: format {header.get('format')!r}, expected {ADAPTER_FORMAT!r}")
    if header.get("parametrisation") != PARAMETRISATION:
        raise AdapterError(f"adapter: parametrisation {header.get('parametrisation')!r}, expected {PARAMETRISATION!r}")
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


def check_fits(adapter: Adapter, base: GfM) -> None:
    """Raise :class:`AdapterError` unless ``adapter`` was made for ``base``'s architecture:
    the same config but for the gamma range, and every tensor an adapter parameter of it
    with its shape."""
    same = dataclasses.replace(adapter.config, gamma_min=base.config.gamma_min, gamma_max=base.config.gamma_max)
    if same != base.config:
        raise AdapterError(f"adapter: made for {adapter.config.to_dict()}, the base is {base.config.to_dict()}")
    allowed = adapter_parameter_names(base)
    state = base.state_dict()
    for name, t in adapter.tensors.items():
        if name not in allowed:
            raise ArchitectureMismatchError(f"adapter: {name!r} is not an adapter parameter of the base")
        if tuple(t.shape) != tuple(state[name].shape):
            raise ArchitectureMismatchError(f"adapter: {name!r} has shape {tuple(t.shape)}, the base's is "
                                            f"{tuple(state[name].shape)}")


def merge_adapter(base: GfM, adapter: Adapter) -> GfM:
    """The whole adapted network: ``base``'s weights with ``adapter``'s tensors in place (a new
    model, eval mode; ``base`` is not changed)."""
    check_fits(adapter, base)
    merged = GfM(adapter.config)
    merged.load_state_dict({**base.state_dict(), **adapter.tensors}, strict=True)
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
