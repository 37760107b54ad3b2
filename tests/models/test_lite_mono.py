"""models/lite_mono.py: the Lite-Mono-8M encoder's layout, strides and stochastic depth."""

import pytest
import torch

from models.checks import GeometryInputError
from models.lite_mono import LITE_MONO_8M_DILATIONS, LiteMonoEncoder, drop_path


def test_lite_mono_encoder_channels_and_strides():
    enc = LiteMonoEncoder()
    feats = enc(torch.rand(1, 3, 64, 96))
    assert enc.num_ch_enc == [64, 128, 224] and enc.feature_strides == [4, 8, 16]
    assert [f.shape[1:] for f in feats] == [(64, 16, 24), (128, 8, 12), (224, 4, 6)]
    lgfi = [type(b).__name__ for b in enc.stages[2]]
    assert lgfi == ["DilatedConvBlock"] * 9 + ["LGFIBlock"]
    assert [b.dwconv.dilation[0] for b in enc.stages[2][:-1]] == [1, 2, 3, 1, 2, 3, 2, 4, 6]
    assert tuple(b.dwconv.dilation[0] for b in enc.stages[2][:-1]) == LITE_MONO_8M_DILATIONS[2]


def test_smaller_configuration_and_mismatched_lengths():
    enc = LiteMonoEncoder(channels=(16, 32), depths=(2, 3), dilations=((1,), (1, 2)), heads=(2, 2),
                          pos_embedding=(True, False))
    feats = enc(torch.rand(2, 3, 32, 64))
    assert [tuple(f.shape) for f in feats] == [(2, 16, 8, 16), (2, 32, 4, 8)]
    with pytest.raises(ValueError, match="lengths differ"):
        LiteMonoEncoder(channels=(16, 32), depths=(2,), dilations=((1,),), heads=(2,), pos_embedding=(True,))
    with pytest.raises(ValueError, match=r"dilations\[1\]: expected 2 rates"):
        LiteMonoEncoder(channels=(16, 32), depths=(2, 3), dilations=((1,), (1,)), heads=(2, 2),
                        pos_embedding=(True, False))


def test_encoder_rejects_non_rgb_input():
    with pytest.raises(GeometryInputError, match="image"):
        LiteMonoEncoder()(torch.rand(1, 6, 32, 32))


def test_drop_path_is_identity_in_eval_and_drops_whole_samples_in_training():
    x = torch.ones(64, 3, 2, 2)
    assert drop_path(x, 0.5, training=False) is x
    assert drop_path(x, 0.0, training=True) is x
    torch.manual_seed(0)
    y = drop_path(x, 0.5, training=True)
    per_sample = y.flatten(1)
    # each sample is either dropped (0) or kept and rescaled by 1 / keep (2)
    assert set(per_sample.unique().tolist()) == {0.0, 2.0}
    assert (per_sample == per_sample[:, :1]).all()
    assert 10 < int((per_sample[:, 0] == 0).sum()) < 54
