"""Frozen, validated configuration dataclasses for every network, and the variant table.

A config fully describes an architecture (never its weights): the checkpoint stores
``config.to_dict()`` as JSON and rebuilds the model from :func:`config_from_dict`.
Named variants live in :data:`VARIANTS`; add one with :func:`register_variant`.

Example:
    >>> cfg = GfMConfig()
    >>> GfMConfig.from_dict(cfg.to_dict()) == cfg
    True
    >>> cfg.gamma_range
    GammaRange(min=-0.1, max=5.0)
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar, Union

from models.gamma_map import DEFAULT_ALPHA, KITTI_RANGE, LOW_PITCHED_RANGE, GammaRange

__all__ = [
    "ENCODERS",
    "POSE_ENCODERS",
    "VARIANTS",
    "ConfigError",
    "DepthNetConfig",
    "GfMConfig",
    "ModelConfig",
    "PoseNetConfig",
    "config_from_dict",
    "input_size",
    "register_variant",
]

ENCODERS = ("lite-mono-8m", "effnet-lite0")
"""Encoder names accepted by :class:`GfMConfig` and :class:`DepthNetConfig`."""

POSE_ENCODERS = ("resnet18", "effnet-lite0")
"""Encoder names accepted by :class:`PoseNetConfig`."""

INPUT_MULTIPLE = 32
"""Input height and width must be multiples of this (the deepest encoder stride)."""


class ConfigError(ValueError):
    """A configuration value or dictionary is invalid."""


def _check_size(cls_name: str, height: int, width: int) -> None:
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ConfigError(f"{cls_name}.{name}: expected a positive int, got {value!r}")
        if value % INPUT_MULTIPLE:
            raise ConfigError(
                f"{cls_name}.{name}: must be a multiple of {INPUT_MULTIPLE}, got {value}"
            )


def _check_choice(cls_name: str, name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{cls_name}.{name}: expected one of {choices}, got {value!r}")


def _check_finite_positive(cls_name: str, name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{cls_name}.{name}: expected a number, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{cls_name}.{name}: must be finite and > 0, got {value}")


_C = TypeVar("_C", bound="_ConfigBase")


class _ConfigBase:
    """Shared ``to_dict`` / ``from_dict`` for the frozen config dataclasses."""

    KIND: ClassVar[str]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict of the fields."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: type[_C], data: dict[str, Any]) -> _C:
        """Build from :meth:`to_dict` output; unknown or missing keys raise :class:`ConfigError`."""
        if not isinstance(data, dict):
            raise ConfigError(f"{cls.__name__}: expected a dict, got {type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"{cls.__name__}: unknown keys {unknown}")
        try:
            return cls(**data)
        except TypeError as e:  # a required field is missing
            raise ConfigError(f"{cls.__name__}: {e}") from e


@dataclass(frozen=True)
class GfMConfig(_ConfigBase):
    """Gamma-from-Mono network: encoder, gamma output range and nominal input size.

    Args:
        encoder: one of :data:`ENCODERS`.
        gamma_min: gamma at sigmoid 0 (see :mod:`models.gamma_map`).
        gamma_max: gamma at sigmoid 1, ``> gamma_min``.
        alpha: log-space non-linearity, ``> 0``.
        height: nominal input height in pixels (training / export size), multiple of 32.
        width: nominal input width in pixels, multiple of 32.
    """

    KIND: ClassVar[str] = "gfm"

    encoder: str = "lite-mono-8m"
    gamma_min: float = KITTI_RANGE.min
    gamma_max: float = KITTI_RANGE.max
    alpha: float = DEFAULT_ALPHA
    height: int = 192
    width: int = 640

    def __post_init__(self) -> None:
        _check_choice("GfMConfig", "encoder", self.encoder, ENCODERS)
        try:
            GammaRange(self.gamma_min, self.gamma_max)
        except ValueError as e:
            raise ConfigError(f"GfMConfig: {e}") from e
        _check_finite_positive("GfMConfig", "alpha", self.alpha)
        _check_size("GfMConfig", self.height, self.width)

    @property
    def gamma_range(self) -> GammaRange:
        """The output interval as a :class:`GammaRange`."""
        return GammaRange(self.gamma_min, self.gamma_max)


@dataclass(frozen=True)
class DepthNetConfig(_ConfigBase):
    """Depth-only baseline (Monodepth2-style disparity head on the same encoder).

    Args:
        encoder: one of :data:`ENCODERS`.
        min_depth: depth at disparity sigmoid 1, metres, ``> 0``.
        max_depth: depth at disparity sigmoid 0, metres, ``> min_depth``.
        height: nominal input height, multiple of 32.
        width: nominal input width, multiple of 32.
    """

    KIND: ClassVar[str] = "depth"

    encoder: str = "lite-mono-8m"
    min_depth: float = 0.1
    max_depth: float = 100.0
    height: int = 192
    width: int = 640

    def __post_init__(self) -> None:
        _check_choice("DepthNetConfig", "encoder", self.encoder, ENCODERS)
        _check_finite_positive("DepthNetConfig", "min_depth", self.min_depth)
        _check_finite_positive("DepthNetConfig", "max_depth", self.max_depth)
        if not self.min_depth < self.max_depth:
            raise ConfigError(
                f"DepthNetConfig: min_depth must be < max_depth, got {self.min_depth}, {self.max_depth}"
            )
        _check_size("DepthNetConfig", self.height, self.width)


@dataclass(frozen=True)
class PoseNetConfig(_ConfigBase):
    """Relative-pose network on two stacked RGB frames (6 input channels).

    Args:
        encoder: one of :data:`POSE_ENCODERS`.
        height: nominal input height, multiple of 32.
        width: nominal input width, multiple of 32.
    """

    KIND: ClassVar[str] = "pose"

    encoder: str = "resnet18"
    height: int = 192
    width: int = 640

    def __post_init__(self) -> None:
        _check_choice("PoseNetConfig", "encoder", self.encoder, POSE_ENCODERS)
        _check_size("PoseNetConfig", self.height, self.width)


ModelConfig = Union[GfMConfig, DepthNetConfig, PoseNetConfig]

_KINDS: dict[str, type[_ConfigBase]] = {c.KIND: c for c in (GfMConfig, DepthNetConfig, PoseNetConfig)}


def config_from_dict(kind: str, data: dict[str, Any]) -> ModelConfig:
    """Rebuild a config from its architecture kind (``"gfm"``, ``"depth"``, ``"pose"``) and dict.

    Raises:
        ConfigError: unknown kind, unknown/missing keys or invalid values.
    """
    if kind not in _KINDS:
        raise ConfigError(f"kind: unknown architecture {kind!r}, expected one of {sorted(_KINDS)}")
    return _KINDS[kind].from_dict(data)  # type: ignore[return-value]


def input_size(config: ModelConfig, width: int | None = None, height: int | None = None) -> tuple[int, int]:
    """``(width, height)`` in pixels a network of ``config`` runs at: each given side, else the
    config's nominal one.

    The one input-size rule: prediction, adaptation, the gate's canary and serving (where
    ``width, height`` are the settings' ``model_width, model_height``) all take their size here.

    Example:
        >>> input_size(GfMConfig()), input_size(GfMConfig(), 320, None)
        ((640, 192), (320, 192))
    """
    return int(width or config.width), int(height or config.height)


VARIANTS: dict[str, ModelConfig] = {}
"""Registered variant name -> config. Read it; add entries with :func:`register_variant`."""


def register_variant(name: str, config: ModelConfig) -> ModelConfig:
    """Register ``config`` under ``name``; warns (and replaces) if the name is taken."""
    if name in VARIANTS:
        warnings.warn(f"variant {name!r} is registered twice; the new config replaces it", stacklevel=2)
    VARIANTS[name] = config
    return config


register_variant("gfm-lite-mono-8m", GfMConfig())
register_variant(
    "gfm-lite-mono-8m-lowpitch",
    GfMConfig(gamma_min=LOW_PITCHED_RANGE.min, gamma_max=LOW_PITCHED_RANGE.max),
)
register_variant("gfm-effnet-lite0", GfMConfig(encoder="effnet-lite0"))
register_variant("depth-lite-mono-8m", DepthNetConfig())
register_variant("depth-effnet-lite0", DepthNetConfig(encoder="effnet-lite0"))
register_variant("posenet-resnet18", PoseNetConfig())
register_variant("posenet-effnet-lite0", PoseNetConfig(encoder="effnet-lite0"))
