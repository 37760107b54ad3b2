"""The service's one doorway to ``models``' checkpoint I/O.

Weights are always safetensors with the JSON config in the header (``models.checkpoint``);
this module adds what the service needs around it: building the base model (shipped
weights, or a seeded fresh network recorded as "untrained"), checkpoint bytes for the
blob store, and validation of uploaded weights (parses, builds, all tensors finite).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from gfm_service.errors import BadInput
from gfm_service.schemas.models import Provenance
from gfm_service.settings import Settings
from models.adapters import Adapter, adapter_bytes, check_fits, is_adapter, load_adapter, merge_adapter
from models.checkpoint import (
    CheckpointError,
    NonFiniteWeightsError,
    checkpoint_bytes,
    load_checkpoint,
    read_checkpoint_meta,
    read_tensor_shapes,
)
from models.config import ConfigError, GfMConfig, config_from_dict
from models.gfm import GfM
from models.registry import build_model, default_weights_path, variant_config

__all__ = ["LoadedWeights", "adapter_to_bytes", "base_weights", "checkpoint_to_bytes", "fresh_config",
           "check_adapter_fits", "is_adapter_bytes", "load_adapter_bytes", "load_weights", "load_weights_bytes", "merged_checkpoint", "merged_network",
           "provenance_of"]

log = logging.getLogger("gfm_service.weights")


@dataclass(frozen=True)
class LoadedWeights:
    """A network rebuilt from a checkpoint, its config as a dict, and its provenance."""

    model: GfM
    config: dict[str, Any]
    provenance: dict[str, Any]


def checkpoint_to_bytes(model: GfM, provenance: Provenance) -> bytes:
    """Serialise ``model`` as a safetensors checkpoint (float32) that carries ``provenance``."""
    return checkpoint_bytes(model, provenance.model_dump(mode="json", exclude_none=True), dtype=torch.float32)


def adapter_to_bytes(tensors: dict[str, torch.Tensor], config: GfMConfig, base_sha256: str,
                     provenance: Provenance) -> bytes:
    """The adapter file of ``tensors`` (an adapter-mode run's ``AdaptOutcome.adapter``) for a
    network of ``config`` on the base whose stored weights hash to ``base_sha256``."""
    return adapter_bytes(tensors, config, base_sha256, provenance.model_dump(mode="json", exclude_none=True))


def is_adapter_bytes(data: bytes) -> bool:
    """True for an adapter file, False for a whole checkpoint.

    Raises:
        BadInput: neither (``invalid_weights``).
    """
    try:
        return is_adapter(data)
    except CheckpointError as e:
        raise BadInput(f"weights: not a valid GfM checkpoint ({e})", code="invalid_weights") from e


def load_adapter_bytes(data: bytes) -> Adapter:
    """Validate uploaded adapter bytes (format, base digest, finite tensors).

    Raises:
        BadInput: ``invalid_weights`` or ``nonfinite_weights``.
    """
    try:
        return load_adapter(data)
    except NonFiniteWeightsError as e:
        raise BadInput(f"weights: not a valid GfM adapter ({e})", code="nonfinite_weights") from e
    except CheckpointError as e:
        raise BadInput(f"weights: not a valid GfM adapter ({e})", code="invalid_weights") from e


def check_adapter_fits(adapter: bytes, base: bytes) -> Adapter:
    """The adapter of ``adapter`` bytes, checked against the base checkpoint's header alone
    (config and tensor shapes: no network is built).

    Raises:
        BadInput: not a valid adapter, or one that does not fit the base (``invalid_weights``).
    """
    loaded = load_adapter_bytes(adapter)
    try:
        meta = read_checkpoint_meta(base)
        config = config_from_dict(meta.architecture, meta.config)
        if not isinstance(config, GfMConfig):
            raise CheckpointError(f"the base is a {meta.architecture!r} network, not a GfM")
        check_fits(loaded, config, read_tensor_shapes(base))
    except (CheckpointError, ConfigError) as e:
        raise BadInput(f"weights: the adapter does not fit its base ({e})", code="invalid_weights") from e
    return loaded


def merged_network(base: bytes, adapter: bytes) -> GfM:
    """The whole network of an adapter version: its base's weights with the adapter's in place.

    Raises:
        BadInput: the adapter does not fit the base (``invalid_weights``).
    """
    try:
        return merge_adapter(load_weights(base).model, load_adapter(adapter))
    except CheckpointError as e:
        raise BadInput(f"weights: the adapter does not fit its base ({e})", code="invalid_weights") from e


def merged_checkpoint(base: bytes, adapter: bytes, provenance: Provenance) -> bytes:
    """The standalone checkpoint of an adapter version (its base with it merged in, float32,
    carrying the version's ``provenance``): the same bytes wherever and whenever it is built,
    so its sha256 is recorded the first time (``merged_sha256``) and checked every later time."""
    return checkpoint_to_bytes(merged_network(base, adapter), provenance)


def load_weights(source: Path | bytes) -> LoadedWeights:
    """Rebuild a GfM network from a checkpoint file or bytes (eval mode, CPU).

    Raises:
        models.checkpoint.CheckpointError: unreadable, mismatched or non-finite tensors.
        BadInput: a valid checkpoint of another architecture.
    """
    loaded = load_checkpoint(source)
    if not isinstance(loaded.model, GfM):
        raise BadInput(
            f"weights: checkpoint holds a {type(loaded.model).__name__}, not a GfM network", code="invalid_weights"
        )
    return LoadedWeights(model=loaded.model.eval(), config=loaded.config.to_dict(),
                         provenance=dict(loaded.meta.provenance))


def provenance_of(recorded: dict[str, Any], **overrides: Any) -> Provenance:
    """The typed provenance of a checkpoint's recorded dict, with ``overrides`` applied.

    Raises:
        BadInput: a recorded field has the wrong type (e.g. ``"trained": "maybe"``).
    """
    try:
        return Provenance.model_validate({**recorded, **overrides})
    except ValidationError as e:
        first = e.errors()[0]
        field = ".".join(str(x) for x in first["loc"])
        raise BadInput(f"weights: checkpoint provenance field {field!r}: {first['msg']}", code="invalid_weights") from None


def load_weights_bytes(data: bytes) -> LoadedWeights:
    """Validate uploaded checkpoint bytes: parse, rebuild (``load_checkpoint`` rejects
    mismatched and non-finite tensors).

    Raises:
        BadInput: not a safetensors GfM checkpoint, or NaN/inf in a tensor.
    """
    try:
        loaded = load_weights(data)
    except NonFiniteWeightsError as e:
        raise BadInput(f"weights: not a valid GfM checkpoint ({e})", code="nonfinite_weights") from e
    except CheckpointError as e:
        raise BadInput(f"weights: not a valid GfM checkpoint ({e})", code="invalid_weights") from e
    return loaded


def base_weights(settings: Settings) -> tuple[bytes, Provenance]:
    """Checkpoint bytes and provenance of the base model.

    Order: ``settings.base_weights`` if set (must exist), else the weights ``models`` ships
    (``default_weights_path()``) if the file exists, else a fresh network seeded with
    ``settings.seed`` whose provenance says ``"untrained"``.
    """
    path = settings.base_weights
    if path is None:
        shipped = default_weights_path(settings.model_variant)
        path = shipped if shipped.exists() else None
    elif not Path(path).exists():
        raise FileNotFoundError(f"base_weights: {path} does not exist")
    if path is not None:
        loaded = load_weights(Path(path))
        prov = provenance_of(loaded.provenance, source="base", base_weights_file=str(path))
        log.info("base weights loaded", extra={"path": str(path)})
        return Path(path).read_bytes(), prov
    config = fresh_config(settings)
    torch.manual_seed(settings.seed)
    model = build_model(config)
    prov = Provenance(trained=False, source="base", seed=settings.seed, variant=settings.model_variant,
                      note="no base weights file found; seeded random initialisation")
    log.warning("no base weights found: serving an UNTRAINED seeded model", extra={"seed": settings.seed})
    return checkpoint_to_bytes(model, prov), prov


def fresh_config(settings: Settings) -> GfMConfig:
    """The configured variant at the configured model input size.

    Raises:
        ValueError: an unknown variant (:class:`models.config.ConfigError`), or one that is not a GfM.
    """
    config = variant_config(settings.model_variant, width=settings.model_width, height=settings.model_height)
    if not isinstance(config, GfMConfig):
        raise ValueError(f"model_variant: {settings.model_variant!r} is not a GfM variant")
    return config
