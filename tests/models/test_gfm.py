"""models/gfm.py: the GfM network's outputs at several sizes, parameter count, input checks."""

import pytest
import torch

from models.checks import GeometryInputError
from models.config import GfMConfig
from models.gfm import NUM_SCALES, GfM, check_image

PAPER_PARAMS = (8.5e6, 9.3e6)


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@pytest.fixture(scope="module")
def gfm() -> GfM:
    torch.manual_seed(0)
    return GfM(GfMConfig()).eval()


def test_gfm_default_parameter_count_matches_paper(gfm):
    # paper: 8.88M; this implementation: 8,879,455
    assert PAPER_PARAMS[0] <= n_params(gfm) <= PAPER_PARAMS[1]


def test_gfm_outputs_at_kitti_size(gfm, check_pyramid):
    with torch.inference_mode():
        out = gfm(torch.rand(1, 3, 192, 640))
    check_pyramid(out.gamma, 1, 192, 640)
    check_pyramid(out.sigmoid, 1, 192, 640)
    assert out.normal.shape == (1, 3)
    for g in out.gamma:
        assert g.min() >= -0.1 - 1e-6 and g.max() <= 5.0 + 1e-6


@pytest.mark.parametrize("height, width", [(96, 320), (128, 256)])
def test_gfm_outputs_at_other_sizes(gfm, check_pyramid, height, width):
    with torch.inference_mode():
        out = gfm(torch.rand(2, 3, height, width))
    check_pyramid(out.gamma, 2, height, width)
    torch.testing.assert_close(out.normal.norm(dim=1), torch.ones(2))


def test_gamma_sigmoid_and_logits_are_one_chain(gfm):
    """sigmoid = sigmoid(logits) and gamma maps the sigmoid into the configured range."""
    with torch.inference_mode():
        out = gfm(torch.rand(1, 3, 64, 96))
    assert out.logits is not None and len(out.logits) == len(out.sigmoid) == len(out.gamma) == NUM_SCALES
    for logit, sig, gamma in zip(out.logits, out.sigmoid, out.gamma):
        torch.testing.assert_close(sig, torch.sigmoid(logit))
        # gamma_from_sigmoid is increasing in the sigmoid
        order = sig.flatten().argsort()
        assert (gamma.flatten()[order].diff() >= -1e-6).all()


def test_untrained_normal_is_level_camera(gfm):
    with torch.inference_mode():
        n = gfm(torch.rand(2, 3, 64, 64)).normal
    torch.testing.assert_close(n, torch.tensor([[0.0, -1.0, 0.0]] * 2), atol=0.02, rtol=0)


def test_gfm_rejects_bad_input(gfm):
    with pytest.raises(GeometryInputError, match="multiples of 32"):
        gfm(torch.rand(1, 3, 100, 64))
    with pytest.raises(GeometryInputError, match="image"):
        gfm(torch.rand(3, 64, 64))


def test_check_image_names_the_argument_and_channels():
    check_image(torch.rand(1, 6, 32, 64), "pair", channels=6)
    with pytest.raises(GeometryInputError, match=r"pair: expected shape \(B, 6, H, W\)"):
        check_image(torch.rand(1, 3, 32, 64), "pair", channels=6)
    with pytest.raises(GeometryInputError, match="floating-point"):
        check_image(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))


def test_every_gfm_parameter_gets_a_gradient():
    model = GfM(GfMConfig()).train()
    out = model(torch.rand(1, 3, 64, 64))
    (sum(g.mean() for g in out.gamma) + out.normal[:, 1].sum()).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert missing == []
