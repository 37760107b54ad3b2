"""models/registry.py: every registered variant builds; names and configs resolve."""

import pytest
import torch

from models.config import VARIANTS, ConfigError, DepthNetConfig, GfMConfig, PoseNetConfig
from models.depth_net import DepthNet
from models.gfm import GfM
from models.posenet import PoseNet
from models.registry import (
    DEFAULT_VARIANT,
    build_model,
    default_weights_path,
    get_config,
    list_variants,
    variant_config,
)

KINDS = {GfMConfig: (GfM, "GfMOutput"), DepthNetConfig: (DepthNet, "DepthNetOutput"), PoseNetConfig: (PoseNet, "PoseOutput")}


@pytest.mark.parametrize("name", list_variants())
def test_every_registered_variant_builds_and_runs(name):
    model = build_model(name).eval()
    cls, output = KINDS[type(VARIANTS[name])]
    assert type(model) is cls and model.config == get_config(name) and model.training is False
    x = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        out = model(x, x) if isinstance(model, PoseNet) else model(x)
    assert type(out).__name__ == output
    assert default_weights_path(name).name == f"{name}.safetensors"


def test_list_variants_is_the_sorted_table_and_holds_the_default():
    assert list_variants() == sorted(VARIANTS) and DEFAULT_VARIANT in list_variants()
    assert build_model("posenet-resnet18").training  # freshly built models are in train mode


def test_build_from_a_config_object():
    model = build_model(GfMConfig(encoder="lite-mono-8m", height=32, width=64, alpha=2.0))
    assert isinstance(model, GfM) and model.config.alpha == 2.0


def test_unknown_variant_and_pretrained_without_weights():
    with pytest.raises(ConfigError, match="unknown name"):
        build_model("nope")
    with pytest.raises(ConfigError, match="gfm-lite-mono-8m"):  # the message lists the known names
        get_config("nope")
    with pytest.raises(ConfigError, match="pretrained"):
        build_model("gfm-lite-mono-8m", pretrained=True)
    with pytest.raises(ConfigError, match="unsupported config type"):
        build_model(object())  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown name"):
        default_weights_path("nope")


def test_default_weights_path_is_in_the_package():
    path = default_weights_path()
    assert path.parent.name == "weights" and path.parent.parent.name == "models"
    assert path.stem == DEFAULT_VARIANT


def test_variant_config_changes_only_what_is_asked():
    base = get_config("gfm-lite-mono-8m")
    resized = variant_config("gfm-lite-mono-8m", width=320, height=96)
    assert (resized.width, resized.height) == (320, 96) and resized.encoder == base.encoder
    assert resized.gamma_range == base.gamma_range and get_config("gfm-lite-mono-8m") == base
    ranged = variant_config("gfm-lite-mono-8m", gamma_range=(-0.5, 2.0))
    assert (ranged.gamma_min, ranged.gamma_max, ranged.width) == (-0.5, 2.0, base.width)
    assert variant_config("posenet-resnet18") == get_config("posenet-resnet18")
    with pytest.raises(ConfigError, match="multiple of 32"):
        variant_config("depth-lite-mono-8m", width=100)
    with pytest.raises(ConfigError, match="unknown name"):
        variant_config("nope", width=320)
