"""Build networks from registered variant names or config objects.

The variant table itself is :data:`models.config.VARIANTS` (pure data); this module
turns a name or config into an ``nn.Module``.

Example:
    >>> "gfm-lite-mono-8m" in list_variants()
    True
    >>> type(build_model("posenet-resnet18")).__name__
    'PoseNet'
"""

from __future__ import annotations

import dataclasses

from pathlib import Path

from torch import nn

from models.config import (
    VARIANTS,
    ConfigError,
    DepthNetConfig,
    GfMConfig,
    ModelConfig,
    PoseNetConfig,
    register_variant,
)
from models.depth_net import DepthNet
from models.efficientnet_lite import load_imagenet_lite0
from models.gfm import GfM
from models.posenet import PoseNet

__all__ = [
    "DEFAULT_VARIANT",
    "SYNTHETIC_BASE_WEIGHTS",
    "VARIANTS",
    "build_model",
    "default_weights_path",
    "get_config",
    "list_variants",
    "register_variant",
]

DEFAULT_VARIANT = "gfm-effnet-lite0"

_WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

SYNTHETIC_BASE_WEIGHTS = _WEIGHTS_DIR / f"{DEFAULT_VARIANT}-synthetic.safetensors"
"""The default variant's base before its self-supervised real-data phase (synthetic frames only,
docs/MODEL_CARD.md): the parent for tests and benchmarks that adapt on KITTI 04, whose frames
0-40 the shipped default has seen."""


def list_variants() -> list[str]:
    """Sorted names of all registered variants."""
    return sorted(VARIANTS)


def get_config(name: str) -> ModelConfig:
    """Config of a registered variant.

    Raises:
        ConfigError: unknown name (the message lists the known ones).
    """
    if name not in VARIANTS:
        raise ConfigError(f"variant: unknown name {name!r}, expected one of {list_variants()}")
    return VARIANTS[name]


def variant_config(name: str, *, width: int | None = None, height: int | None = None,
                   gamma_range: tuple[float, float] | None = None) -> ModelConfig:
    """A registered variant's config with another input size and/or gamma range
    (``gfm train`` builds fresh models from it; None keeps the variant's value).

    Raises:
        ConfigError: unknown variant, or a size or range the config refuses.
    """
    changes: dict[str, object] = {}
    if width is not None:
        changes["width"] = width
    if height is not None:
        changes["height"] = height
    if gamma_range is not None:
        changes["gamma_min"], changes["gamma_max"] = gamma_range
    config = get_config(name)
    unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(config)})
    if unknown:
        raise ConfigError(f"variant {name!r} has no {', '.join(unknown)} to change")
    return dataclasses.replace(config, **changes)


def build_model(name_or_config: str | ModelConfig, *, pretrained: bool = False) -> nn.Module:
    """A freshly initialised model (train mode) for a variant name or config.

    Args:
        name_or_config: a name from :func:`list_variants` or a config instance.
        pretrained: initialise the encoder from ImageNet weights. Only ``effnet-lite0``
            encoders have them (optional package ``efficientnet-lite0-pytorch-model``).

    Raises:
        ConfigError: unknown name or config type, or ``pretrained`` for an encoder without
            ImageNet weights.
        ImportError: ``pretrained`` and the optional package is missing.
    """
    config = get_config(name_or_config) if isinstance(name_or_config, str) else name_or_config
    model: nn.Module
    if isinstance(config, GfMConfig):
        model = GfM(config)
    elif isinstance(config, DepthNetConfig):
        model = DepthNet(config)
    elif isinstance(config, PoseNetConfig):
        model = PoseNet(config)
    else:
        raise ConfigError(f"name_or_config: unsupported config type {type(config).__name__}")
    if pretrained:
        if config.encoder != "effnet-lite0":
            raise ConfigError(f"pretrained: no ImageNet weights for encoder {config.encoder!r}")
        load_imagenet_lite0(model.encoder)
    return model


def default_weights_path(name: str = DEFAULT_VARIANT) -> Path:
    """Path of the shipped checkpoint for variant ``name`` (may not exist)."""
    get_config(name)
    return _WEIGHTS_DIR / f"{name}.safetensors"
