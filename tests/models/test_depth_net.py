"""models/depth_net.py: the depth baseline's pyramid and Monodepth2's disp_to_depth."""

import pytest
import torch

from models.config import DepthNetConfig
from models.depth_net import DepthNet, disp_to_depth


@pytest.fixture(scope="module")
def net() -> DepthNet:
    torch.manual_seed(0)
    return DepthNet(DepthNetConfig()).eval()


@pytest.mark.parametrize("height, width", [(96, 320), (128, 256)])
def test_depth_net_outputs(net, check_pyramid, height, width):
    with torch.inference_mode():
        out = net(torch.rand(1, 3, height, width))
    check_pyramid(out.disparity, 1, height, width)
    check_pyramid(out.depth, 1, height, width)
    assert out.depth[0].min() >= 0.1 - 1e-5 and out.depth[0].max() <= 100.0 + 1e-3
    torch.testing.assert_close(out.depth[1], disp_to_depth(out.disparity[1], 0.1, 100.0))


def test_disp_to_depth_end_points_and_monotonic():
    disp = torch.linspace(0.0, 1.0, 11)
    depth = disp_to_depth(disp, 0.5, 50.0)
    assert depth[0].item() == pytest.approx(50.0) and depth[-1].item() == pytest.approx(0.5)
    assert (depth.diff() < 0).all()
    # inverse depth is affine in the disparity
    torch.testing.assert_close((1 / depth).diff(), torch.full((10,), (2.0 - 0.02) / 10))


def test_depth_net_finest_scale_only_matches_the_full_decoder(net):
    x = torch.rand(1, 3, 32, 64)
    with torch.inference_mode():
        full, one = net(x), net(x, num_scales=1)
    assert len(one.depth) == 1
    torch.testing.assert_close(one.depth[0], full.depth[0], rtol=0, atol=0)
