"""models/config.py: validated frozen configs, their dict round trip, the variant table."""

import dataclasses

import pytest

from models.config import (
    ENCODERS,
    INPUT_MULTIPLE,
    POSE_ENCODERS,
    VARIANTS,
    ConfigError,
    DepthNetConfig,
    GfMConfig,
    PoseNetConfig,
    config_from_dict,
    input_size,
    register_variant,
)
from models.gamma_map import LOW_PITCHED_RANGE


def test_registering_a_name_twice_warns():
    register_variant("test-dup", GfMConfig())
    try:
        with pytest.warns(UserWarning, match="twice"):
            register_variant("test-dup", GfMConfig(alpha=1.0))
        assert VARIANTS["test-dup"].alpha == 1.0
    finally:
        del VARIANTS["test-dup"]


@pytest.mark.parametrize("config", [GfMConfig(), DepthNetConfig(), PoseNetConfig(encoder="effnet-lite0")])
def test_config_round_trip(config):
    assert config_from_dict(config.KIND, config.to_dict()) == config


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_every_variant_round_trips_through_its_dict(name):
    config = VARIANTS[name]
    data = config.to_dict()
    assert set(data) == {f.name for f in dataclasses.fields(config)}
    assert config_from_dict(config.KIND, data) == config


@pytest.mark.parametrize(
    "kwargs",
    [
        {"encoder": "vgg"},
        {"height": 100},
        {"width": 0},
        {"height": 64.0},
        {"width": True},
        {"gamma_min": 1.0, "gamma_max": 1.0},
        {"gamma_max": float("nan")},
        {"alpha": -1.0},
        {"alpha": "1"},
    ],
)
def test_gfm_config_rejects_invalid(kwargs):
    with pytest.raises(ConfigError):
        GfMConfig(**kwargs)


@pytest.mark.parametrize(
    "cls, kwargs, message",
    [
        (DepthNetConfig, {"min_depth": 0.0}, "min_depth: must be finite and > 0"),
        (DepthNetConfig, {"max_depth": float("inf")}, "max_depth: must be finite and > 0"),
        (DepthNetConfig, {"encoder": "resnet18"}, "DepthNetConfig.encoder"),
        (PoseNetConfig, {"encoder": "lite-mono-8m"}, "PoseNetConfig.encoder"),
        (PoseNetConfig, {"width": 33}, f"multiple of {INPUT_MULTIPLE}"),
    ],
)
def test_other_configs_reject_invalid_with_the_field_named(cls, kwargs, message):
    with pytest.raises(ConfigError, match=message):
        cls(**kwargs)


def test_config_from_dict_rejects_unknown_keys_and_kinds():
    with pytest.raises(ConfigError, match="unknown keys"):
        GfMConfig.from_dict({**GfMConfig().to_dict(), "extra": 1})
    with pytest.raises(ConfigError, match="unknown architecture"):
        config_from_dict("segmenter", {})
    with pytest.raises(ConfigError, match="max_depth"):
        DepthNetConfig(min_depth=10.0, max_depth=1.0)
    with pytest.raises(ConfigError, match="expected a dict"):
        PoseNetConfig.from_dict([("encoder", "resnet18")])


def test_from_dict_fills_defaults_and_validates_values():
    assert GfMConfig.from_dict({}) == GfMConfig()
    assert PoseNetConfig.from_dict({"width": 320}) == PoseNetConfig(width=320)
    with pytest.raises(ConfigError, match="height"):
        DepthNetConfig.from_dict({"height": 10})


def test_configs_are_frozen_and_kinds_distinct():
    with pytest.raises(dataclasses.FrozenInstanceError):
        GfMConfig().alpha = 2.0  # type: ignore[misc]
    assert {GfMConfig.KIND, DepthNetConfig.KIND, PoseNetConfig.KIND} == {"gfm", "depth", "pose"}


def test_variant_table_uses_the_declared_encoders():
    assert VARIANTS["gfm-lite-mono-8m-lowpitch"].gamma_range == LOW_PITCHED_RANGE
    for config in VARIANTS.values():
        assert config.encoder in (POSE_ENCODERS if isinstance(config, PoseNetConfig) else ENCODERS)


def test_input_size_is_each_given_side_else_the_configs() -> None:
    config = GfMConfig(width=320, height=96)
    assert input_size(config) == (320, 96)
    assert input_size(config, 640, 192) == (640, 192)
    assert input_size(config, None, 192) == (320, 192)
