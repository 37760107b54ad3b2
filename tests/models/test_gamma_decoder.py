"""models/gamma_decoder.py: the multi-scale sigmoid decoder (Monodepth2 layout)."""

import pytest
import torch

from models.gamma_decoder import ConvELU, SigmoidDecoder

LITE_MONO = ([64, 128, 224], [4, 8, 16], (16, 32, 64, 112))


def features(batch: int = 1, height: int = 32, width: int = 48) -> list[torch.Tensor]:
    torch.manual_seed(0)
    return [torch.rand(batch, c, height // s, width // s) for c, s in zip(LITE_MONO[0], LITE_MONO[1])]


def test_outputs_are_sigmoid_maps_finest_first():
    dec = SigmoidDecoder(*LITE_MONO)
    maps = dec(features(2))
    assert [tuple(m.shape) for m in maps] == [(2, 1, 32 // 2**s, 48 // 2**s) for s in range(4)]
    assert all(((m > 0) & (m < 1)).all() for m in maps)
    torch.testing.assert_close(maps, [torch.sigmoid(x) for x in dec.logits(features(2))])


def test_fewer_heads_at_inference_give_the_same_finest_maps():
    dec = SigmoidDecoder(*LITE_MONO).eval()
    with torch.no_grad():
        full, two = dec.logits(features()), dec.logits(features(), num_scales=2)
    assert len(two) == 2
    for a, b in zip(two, full[:2]):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="num_scales"):
        dec.logits(features(), num_scales=5)
    with pytest.raises(ValueError, match="num_scales"):
        dec(features(), num_scales=0)


def test_skips_connect_the_encoder_strides():
    dec = SigmoidDecoder(*LITE_MONO)
    # output strides 1, 2, 4, 8: encoder features exist at 4 and 8 (the deepest, 16, is the input)
    assert dec.skip_index == [-1, -1, 0, 1]
    assert len(dec.up) == len(dec.fuse) == 4 and len(dec.heads) == 4
    # deepest first: stride 8 fuses 112 decoder + 128 encoder channels, stride 4 64 + 64, stride 2 none
    assert [f[0].in_channels for f in dec.fuse] == [112 + 128, 64 + 64, 32, 16]


def test_multi_channel_output_and_single_scale_decoder():
    dec = SigmoidDecoder([16, 32], [2, 4], (8, 8), out_channels=3, num_scales=1)
    out = dec([torch.rand(1, 16, 8, 8), torch.rand(1, 32, 4, 4)])
    assert len(out) == 1 and out[0].shape == (1, 3, 16, 16)


@pytest.mark.parametrize(
    "args, message",
    [
        (([], [], ()), "non-empty"),
        (([16, 32], [2], (8,)), "same length"),
        (([16, 32], [2, 6], (8, 8)), "channels"),
        (([16, 32], [2, 4], (8,)), "channels"),
        (([16, 32], [2, 4], (8, 8), 1, 4), "num_scales"),
    ],
)
def test_inconsistent_layouts_are_refused(args, message):
    with pytest.raises(ValueError, match=message):
        SigmoidDecoder(*args)


def test_conv_elu_keeps_the_size_with_reflection_padding():
    block = ConvELU(3, 5)
    assert block[0].padding_mode == "reflect"
    out = block(torch.rand(1, 3, 7, 9))
    assert out.shape == (1, 5, 7, 9) and (out >= -1).all()
