"""models/resnet.py: the ResNet-18 feature extractor (torchvision layout, Monodepth2 taps)."""

import pytest
import torch

from models.checks import GeometryInputError
from models.resnet import BasicBlock, ResNet18Encoder


def test_features_channels_and_strides():
    enc = ResNet18Encoder(in_channels=6).eval()
    with torch.inference_mode():
        feats = enc(torch.rand(2, 6, 64, 96))
    assert enc.num_ch_enc == [64, 64, 128, 256, 512] and enc.feature_strides == [2, 4, 8, 16, 32]
    assert [tuple(f.shape) for f in feats] == [(2, c, 64 // s, 96 // s) for c, s in zip(enc.num_ch_enc, enc.feature_strides)]
    assert all((f >= 0).all() for f in feats)  # every tap follows a ReLU


def test_torchvision_module_names_and_parameter_count():
    enc = ResNet18Encoder()
    names = set(enc.state_dict())
    assert {"conv1.weight", "bn1.running_mean", "layer2.0.downsample.0.weight", "layer4.1.conv2.weight"} <= names
    assert not any(k.startswith("layer1.0.downsample") for k in names)  # stride 1, same width: identity skip
    assert not any(k.startswith("fc.") for k in names)
    # torchvision's resnet18 has 11,689,512 parameters, 513,000 of them in the classifier
    assert sum(p.numel() for p in enc.parameters()) == 11_689_512 - 513_000


def test_input_channels_are_checked():
    with pytest.raises(GeometryInputError, match=r"x: expected shape \(B, 6, H, W\)"):
        ResNet18Encoder(in_channels=6)(torch.rand(1, 3, 32, 32))


def test_basic_block_projection_only_when_needed():
    assert BasicBlock(64, 64, 1).downsample is None
    assert BasicBlock(64, 128, 2).downsample is not None and BasicBlock(64, 128, 1).downsample is not None
    block = BasicBlock(8, 16, 2).eval()
    assert block(torch.rand(1, 8, 10, 10)).shape == (1, 16, 5, 5)


def test_normalisation_is_monodepth2s():
    """A constant 0.45 input is zero after normalisation: conv1 (no bias) sees nothing."""
    enc = ResNet18Encoder().eval()
    with torch.inference_mode():
        f0 = enc(torch.full((1, 3, 32, 32), 0.45))[0]
    # BN of a zero conv output is (0 - running_mean) / sqrt(var + eps) * 1 + 0 = 0 at init
    assert f0.abs().max() < 1e-6
