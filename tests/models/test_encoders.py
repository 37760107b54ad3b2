"""models/encoders.py: the encoder factory and the decoder widths that fit each encoder."""

import pytest
import torch

from models.config import ENCODERS, ConfigError
from models.encoders import build_decoder, build_encoder, decoder_channels


@pytest.mark.parametrize("name", ENCODERS)
def test_every_encoder_builds_and_its_decoder_fits(name):
    encoder = build_encoder(name).eval()
    channels = decoder_channels(name)
    assert 2 ** len(channels) == encoder.feature_strides[-1]  # one width per 2x level
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        feats = encoder(x)
        assert [f.shape[1] for f in feats] == encoder.num_ch_enc
        assert [64 // f.shape[2] for f in feats] == encoder.feature_strides
        maps = build_decoder(encoder, name, num_scales=4)(feats)
    assert [m.shape[-2:] for m in maps] == [torch.Size([64 // 2**s, 96 // 2**s]) for s in range(4)]


def test_unknown_encoders_are_config_errors():
    with pytest.raises(ConfigError, match="vgg"):
        build_encoder("vgg")
    with pytest.raises(ConfigError, match="resnet18"):
        decoder_channels("resnet18")
