"""models/posenet.py: the relative-pose network on two stacked frames."""

import pytest
import torch

from models.checks import GeometryInputError
from models.config import PoseNetConfig
from models.posenet import POSE_SCALE, PoseDecoder, PoseNet


@pytest.fixture(scope="module")
def net() -> PoseNet:
    torch.manual_seed(0)
    return PoseNet(PoseNetConfig()).eval()


@pytest.mark.parametrize("height, width", [(96, 320), (128, 256)])
def test_posenet_outputs(net, height, width):
    with torch.inference_mode():
        out = net(torch.rand(2, 3, height, width), torch.rand(2, 3, height, width))
    assert out.axisangle.shape == (2, 3) and out.translation.shape == (2, 3)
    assert out.axisangle.abs().max() < 1.0  # 0.01 output scaling


def test_posenet_rejects_mismatched_frames(net):
    with pytest.raises(GeometryInputError, match="source"):
        net(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 96))
    with pytest.raises(GeometryInputError, match="target"):
        net(torch.rand(1, 3, 60, 64), torch.rand(1, 3, 60, 64))


def test_posenet_encoders_take_six_channels():
    for encoder, channels in (("resnet18", 512), ("effnet-lite0", 320)):
        net = PoseNet(PoseNetConfig(encoder=encoder))
        assert net.encoder.in_channels == 6 and net.encoder.num_ch_enc[-1] == channels


def test_the_order_of_the_frames_matters(net):
    a, b = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        ab, ba = net(a, b), net(b, a)
    assert not torch.allclose(ab.translation, ba.translation)


def test_pose_decoder_scales_the_spatial_mean():
    torch.manual_seed(0)
    dec = PoseDecoder(8, width=4)
    x = torch.rand(2, 8, 3, 5)
    out = dec(x)
    assert out.shape == (2, 6)
    torch.testing.assert_close(out, POSE_SCALE * dec.net(x).mean(dim=(2, 3)))
