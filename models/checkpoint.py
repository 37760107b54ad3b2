"""Safetensors checkpoints with the architecture config embedded as JSON in the header.

File layout: a standard safetensors file. Its ``__metadata__`` holds one key, ``"gfm"``,
whose value is the JSON of :class:`CheckpointMeta` (format version, architecture kind,
config dict, input size, gamma range, provenance, stored dtype). Loading never unpickles:
the header is parsed as JSON and tensors are read by safetensors.

Validation on load (each failure raises :class:`CheckpointError`, a ``ValueError``):
unreadable bytes or header, unknown format version or architecture, an invalid config,
missing / unexpected tensor names, shape or dtype-kind mismatches and non-finite weights.
``float16`` checkpoints load into ``float32`` models; a ``float32`` checkpoint reproduces
the saved model's outputs bit for bit.

Example:
    >>> from models.registry import build_model
    >>> blob = checkpoint_bytes(build_model("posenet-resnet18"), {"trained_on": "nothing"})
    >>> read_checkpoint_meta(blob).architecture
    'pose'
    >>> type(load_checkpoint(blob).model).__name__
    'PoseNet'
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Union

import safetensors
import safetensors.torch
import torch
from torch import nn

from models.config import ConfigError, GfMConfig, ModelConfig, config_from_dict
from models.files import atomic_write_bytes
from models.registry import build_model

__all__ = [
    "FORMAT_VERSION",
    "ArchitectureMismatchError",
    "CheckpointError",
    "CheckpointMeta",
    "CorruptCheckpointError",
    "LoadedCheckpoint",
    "NonFiniteWeightsError",
    "AdapterCheckpointError",
    "adapter_file_bytes",
    "checkpoint_bytes",
    "load_checkpoint",
    "read_checkpoint_meta",
    "read_tensor_shapes",
    "save_checkpoint",
]

FORMAT_VERSION = 1
"""Version of the embedded metadata layout; bumped on incompatible changes."""

_META_KEY = "gfm"
_MAX_HEADER_BYTES = 100 * 1024 * 1024
_DTYPES = {torch.float32: "float32", torch.float16: "float16"}

Source = Union[str, os.PathLike, bytes, bytearray, memoryview]


class CheckpointError(ValueError):
    """A checkpoint cannot be written or is unreadable, inconsistent or corrupt.

    Catch the subclasses to tell the failures apart (the service maps each to its own
    error code); metadata, config and provenance problems raise this class itself.
    """


class CorruptCheckpointError(CheckpointError):
    """The bytes are not a readable safetensors file: truncated, bad header, bad tensor data."""


class ArchitectureMismatchError(CheckpointError):
    """The tensors do not fit the architecture the metadata names (names, shapes, dtypes, size)."""


class NonFiniteWeightsError(CheckpointError):
    """A weight tensor holds inf or NaN (refused on save and on load)."""


class AdapterCheckpointError(CheckpointError):
    """The file is an adapter (:mod:`models.adapters`), which needs its base to become a network."""


@dataclass(frozen=True)
class CheckpointMeta:
    """Metadata embedded in a checkpoint header.

    Attributes:
        format_version: :data:`FORMAT_VERSION` at write time.
        architecture: ``"gfm"``, ``"depth"`` or ``"pose"`` (the config's ``KIND``).
        config: ``config.to_dict()``.
        input_size: nominal ``(height, width)`` in pixels.
        gamma_range: ``(min, max)`` for GfM models, else ``None``.
        provenance: caller-supplied JSON dict (data, steps, parent checkpoint, ...).
        dtype: dtype the floating tensors are stored in (``"float32"`` / ``"float16"``).
        adapter: None for a whole network; for an adapter file (:mod:`models.adapters`,
            only the adapter's tensors) its format, base sha256 and parametrisation.
    """

    format_version: int
    architecture: str
    config: dict[str, Any]
    input_size: tuple[int, int]
    gamma_range: tuple[float, float] | None
    provenance: dict[str, Any]
    dtype: str
    adapter: dict[str, Any] | None = None

    def to_json(self) -> str:
        fields = asdict(self)
        if fields["adapter"] is None:  # a whole network's header is what it was before adapters existed
            del fields["adapter"]
        return json.dumps(fields, sort_keys=True, allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> CheckpointMeta:
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as e:
            raise CheckpointError(f"checkpoint metadata: invalid JSON ({e})") from e
        if not isinstance(raw, dict):
            raise CheckpointError("checkpoint metadata: expected a JSON object")
        if raw.get("format_version") != FORMAT_VERSION:
            raise CheckpointError(
                f"checkpoint metadata: unsupported format_version {raw.get('format_version')!r}, "
                f"expected {FORMAT_VERSION}"
            )
        try:
            size = raw["input_size"]
            gamma = raw["gamma_range"]
            meta = cls(
                format_version=int(raw["format_version"]),
                architecture=str(raw["architecture"]),
                config=dict(raw["config"]),
                input_size=(int(size[0]), int(size[1])),
                gamma_range=None if gamma is None else (float(gamma[0]), float(gamma[1])),
                provenance=dict(raw["provenance"]),
                dtype=str(raw["dtype"]),
                adapter=None if raw.get("adapter") is None else dict(raw["adapter"]),
            )
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise CheckpointError(f"checkpoint metadata: malformed ({e!r})") from e
        return meta


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A model rebuilt from a checkpoint (``float32``, eval mode, on CPU).

    Attributes:
        model: the network with the stored weights.
        config: its config.
        meta: the header metadata.
    """

    model: nn.Module
    config: ModelConfig
    meta: CheckpointMeta


def _model_config(model: nn.Module) -> ModelConfig:
    config = getattr(model, "config", None)
    if config is None or not hasattr(config, "KIND"):
        raise CheckpointError(
            f"model: {type(model).__name__} has no gfm config (expected GfM, DepthNet or PoseNet)"
        )
    return config


def _meta_for(config: ModelConfig, provenance: dict[str, Any], dtype: str,
              adapter: dict[str, Any] | None = None) -> CheckpointMeta:
    if not isinstance(provenance, dict):
        raise CheckpointError(f"provenance: expected a dict, got {type(provenance).__name__}")
    try:
        provenance = json.loads(json.dumps(provenance, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"provenance: not JSON-serialisable ({e})") from e
    gamma = (config.gamma_min, config.gamma_max) if isinstance(config, GfMConfig) else None
    return CheckpointMeta(
        format_version=FORMAT_VERSION,
        architecture=config.KIND,
        config=config.to_dict(),
        input_size=(config.height, config.width),
        gamma_range=gamma,
        provenance=provenance,
        dtype=dtype,
        adapter=adapter,
    )


def checkpoint_bytes(
    model: nn.Module, provenance: dict[str, Any], dtype: torch.dtype = torch.float32
) -> bytes:
    """Serialise ``model`` (weights + config + provenance) to safetensors bytes.

    Args:
        model: a :class:`~models.gfm.GfM`, :class:`~models.depth_net.DepthNet` or
            :class:`~models.posenet.PoseNet`.
        provenance: JSON-serialisable dict describing where the weights come from.
        dtype: storage dtype of floating tensors, ``torch.float32`` or ``torch.float16``
            (integer buffers are kept as they are).

    Return:
        the file content; identical inputs give identical bytes.

    Raises:
        CheckpointError: unsupported model or dtype, provenance not JSON, or a weight
            that is not finite in ``dtype`` (e.g. overflows float16).
    """
    if dtype not in _DTYPES:
        raise CheckpointError(f"dtype: expected torch.float32 or torch.float16, got {dtype}")
    return _serialise(_meta_for(_model_config(model), provenance, _DTYPES[dtype]), model.state_dict(), dtype)


def adapter_file_bytes(config: ModelConfig, tensors: dict[str, torch.Tensor], provenance: dict[str, Any],
                       adapter: dict[str, Any]) -> bytes:
    """An adapter file (:mod:`models.adapters`): ``tensors`` (float32) with the adapted
    network's ``config``, ``provenance`` and the ``adapter`` header entry; deterministic."""
    return _serialise(_meta_for(config, provenance, "float32", adapter), tensors, torch.float32)


def _serialise(meta: CheckpointMeta, state: dict[str, torch.Tensor], dtype: torch.dtype) -> bytes:
    tensors: dict[str, torch.Tensor] = {}
    for name, value in state.items():
        value = value.detach().cpu()
        if value.is_floating_point():
            value = value.to(dtype)
            if not bool(torch.isfinite(value).all()):
                raise NonFiniteWeightsError(f"model: tensor {name!r} is not finite in {meta.dtype}")
        tensors[name] = value.contiguous()
    return safetensors.torch.save(tensors, metadata={_META_KEY: meta.to_json()})


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    provenance: dict[str, Any],
    dtype: torch.dtype = torch.float32,
) -> Path:
    """Write :func:`checkpoint_bytes` atomically: temp file in the same dir, fsync, rename.

    Return:
        the destination path. Readers never see a partial file.
    """
    path = Path(path)
    atomic_write_bytes(path, checkpoint_bytes(model, provenance, dtype))
    return path


def _read(source: Source, header_only: bool) -> bytes:
    if isinstance(source, (bytes, bytearray, memoryview)):
        return bytes(source)
    path = Path(source)
    try:
        with path.open("rb") as f:
            if not header_only:
                return f.read()
            head = f.read(8)
            return head + f.read(int.from_bytes(head, "little")) if len(head) == 8 else head
    except OSError as e:
        raise CheckpointError(f"checkpoint: cannot read {path} ({e.strerror})") from e


def _parse_meta(data: bytes) -> CheckpointMeta:
    if len(data) < 8:
        raise CorruptCheckpointError("checkpoint: too short to be a safetensors file")
    n = int.from_bytes(data[:8], "little")
    if n > min(len(data) - 8, _MAX_HEADER_BYTES):
        raise CorruptCheckpointError("checkpoint: header length exceeds the data (truncated or corrupt)")
    try:
        header = json.loads(data[8 : 8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorruptCheckpointError(f"checkpoint: header is not valid JSON ({e})") from e
    metadata = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(metadata, dict) or not isinstance(metadata.get(_META_KEY), str):
        raise CheckpointError(f"checkpoint: no {_META_KEY!r} metadata (not a gfm checkpoint)")
    return CheckpointMeta.from_json(metadata[_META_KEY])


def _check_data_length(data: bytes) -> None:
    """Name a truncated file as such (safetensors only says "incomplete metadata")."""
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + n])
    ends = [v["data_offsets"][1] for k, v in header.items()
            if k != "__metadata__" and isinstance(v, dict) and isinstance(v.get("data_offsets"), list)
            and len(v["data_offsets"]) == 2 and isinstance(v["data_offsets"][1], int)]
    need, have = max(ends, default=0), len(data) - 8 - n
    if have < need:
        raise CorruptCheckpointError(f"checkpoint: truncated: the header describes {need} bytes of tensor data, "
                              f"the file holds {have}")


def read_tensor_shapes(source: Source) -> dict[str, tuple[int, ...]]:
    """Name -> shape of every tensor a checkpoint file path or bytes holds, from its header
    alone (no tensor read, no model built).

    Raises:
        CheckpointError: unreadable or not a gfm checkpoint.
    """
    data = _read(source, header_only=True)
    _parse_meta(data)
    header = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])
    try:
        return {k: tuple(int(d) for d in v["shape"]) for k, v in header.items() if k != "__metadata__"}
    except (TypeError, KeyError, ValueError) as e:
        raise CorruptCheckpointError(f"checkpoint: malformed tensor entry in the header ({e!r})") from e


def read_checkpoint_meta(source: Source) -> CheckpointMeta:
    """Read only the header metadata of a checkpoint file path or bytes (no model built).

    Raises:
        CheckpointError: unreadable, not a gfm checkpoint, or malformed metadata.
    """
    return _parse_meta(_read(source, header_only=True))


def _check_tensors(model: nn.Module, tensors: dict[str, torch.Tensor]) -> None:
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise ArchitectureMismatchError(
            f"checkpoint: tensors do not match the architecture: missing {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}"
            f"{' ...' if len(unexpected) > 5 else ''}"
        )
    for name, ref in expected.items():
        value = tensors[name]
        if value.shape != ref.shape:
            raise ArchitectureMismatchError(
                f"checkpoint: {name!r} has shape {tuple(value.shape)}, expected {tuple(ref.shape)}"
            )
        if value.is_floating_point() != ref.is_floating_point():
            raise ArchitectureMismatchError(f"checkpoint: {name!r} has dtype {value.dtype}, expected {ref.dtype}")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise NonFiniteWeightsError(f"checkpoint: {name!r} contains inf or NaN")


def load_checkpoint(source: Source) -> LoadedCheckpoint:
    """Rebuild the model stored in a checkpoint file path or bytes.

    Return:
        :class:`LoadedCheckpoint` with a ``float32`` model in eval mode on CPU.

    Raises:
        CheckpointError: see the module docstring for every check.
    """
    data = _read(source, header_only=False)
    meta = _parse_meta(data)
    if meta.adapter is not None:
        raise AdapterCheckpointError(
            "checkpoint: this file is an adapter (a few parameters on top of a base network), not a whole "
            "network: merge it with its base first (models.adapters.merge_adapter; gfm predict --checkpoint "
            "ADAPTER --base BASE)")
    try:
        config = config_from_dict(meta.architecture, meta.config)
    except ConfigError as e:
        raise CheckpointError(f"checkpoint: {e}") from e
    if meta.input_size != (config.height, config.width):
        raise ArchitectureMismatchError(
            f"checkpoint: input_size {meta.input_size} disagrees with the config "
            f"({config.height}, {config.width})"
        )
    _check_data_length(data)
    try:
        tensors = safetensors.torch.load(data)
    except (safetensors.SafetensorError, ValueError, RuntimeError) as e:
        raise CorruptCheckpointError(f"checkpoint: corrupt tensor data ({e})") from e
    model = build_model(config)
    _check_tensors(model, tensors)
    model.load_state_dict(tensors, strict=True)
    return LoadedCheckpoint(model=model.eval(), config=config, meta=meta)


def average_state_dicts(states: list[dict[str, torch.Tensor]],
                        weights: Sequence[float] | None = None) -> dict[str, torch.Tensor]:
    """The element-wise (weighted) mean of state dicts of one architecture, as
    ``scripts/average_checkpoints.py`` writes it: a uniform model soup, or with ``weights`` a
    weight-space interpolation such as WiSE-FT (Wortsman et al. 2022: ``[1 - a, a]`` of a
    start and its fine-tune). Floating tensors are averaged; integer buffers (BatchNorm's
    batch counters) come from the first.

    Args:
        states: the state dicts.
        weights: one non-negative weight per state, summing to 1; default uniform.

    Raises:
        ValueError: the states differ in their keys or shapes, or the weights are not one
            non-negative finite number per state summing to 1.
    """
    if not states:
        raise ValueError("no state dicts to average")
    if weights is None:
        weights = [1.0 / len(states)] * len(states)
    w = [float(x) for x in weights]
    if len(w) != len(states) or not all(math.isfinite(x) and x >= 0 for x in w) or abs(sum(w) - 1.0) > 1e-6:
        raise ValueError(f"weights: expected {len(states)} non-negative numbers summing to 1, got {list(weights)}")
    keys = list(states[0])
    for state in states[1:]:
        if set(state) != set(keys) or any(state[k].shape != states[0][k].shape for k in keys):
            raise ValueError("state dicts differ in their tensors: not one architecture")
    mix = torch.tensor(w, dtype=torch.float64)
    return {k: torch.einsum("n,n...->...", mix, torch.stack([s[k].double() for s in states])).to(states[0][k].dtype)
            if states[0][k].is_floating_point() else states[0][k] for k in keys}
