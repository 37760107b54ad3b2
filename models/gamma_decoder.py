"""Monodepth2-style multi-scale decoder ending in sigmoid maps (gamma or disparity).

Starting from the deepest encoder feature, each level halves the stride: a 3x3 conv-ELU,
nearest 2x upsampling, concatenation of the encoder feature at that stride (if the
encoder has one), and a second 3x3 conv-ELU. The last ``num_scales`` levels (strides
``2^(num_scales-1) .. 1``) each get a 3x3 conv + sigmoid head. Convolutions use
reflection padding, as in Monodepth2.

Example:
    >>> dec = SigmoidDecoder([64, 128, 224], [4, 8, 16], channels=(16, 32, 64, 112))
    >>> feats = [torch.rand(1, 64, 8, 12), torch.rand(1, 128, 4, 6), torch.rand(1, 224, 2, 3)]
    >>> [s.shape[-2:] for s in dec(feats)]
    [torch.Size([32, 48]), torch.Size([16, 24]), torch.Size([8, 12]), torch.Size([4, 6])]
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ConvELU", "SigmoidDecoder"]


def conv3x3(c_in: int, c_out: int) -> nn.Conv2d:
    """3x3 convolution with reflection padding (keeps H, W)."""
    return nn.Conv2d(c_in, c_out, 3, padding=1, padding_mode="reflect")


class ConvELU(nn.Sequential):
    """Reflection-padded 3x3 conv followed by ELU (Monodepth2 ``ConvBlock``)."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__(conv3x3(c_in, c_out), nn.ELU(inplace=True))


class SigmoidDecoder(nn.Module):
    """Multi-scale decoder to ``num_scales`` sigmoid maps, finest (full resolution) first.

    Args:
        num_ch_enc: channels of the encoder features, shallow to deep.
        feature_strides: their strides (powers of two, increasing); the deepest sets how
            many 2x levels the decoder has (``log2`` of it).
        channels: decoder width at output stride ``2^i`` for ``i = 0 .. log2(max stride) - 1``.
        out_channels: channels of each sigmoid map.
        num_scales: number of output maps (scales ``0 .. num_scales - 1``).

    Shape:
        input: the encoder's list of features for an image ``(B, 3, H, W)``;
        output: ``[(B, out_channels, H / 2^s, W / 2^s) for s in range(num_scales)]``,
        values in ``(0, 1)``.
    """

    def __init__(
        self,
        num_ch_enc: Sequence[int],
        feature_strides: Sequence[int],
        channels: Sequence[int],
        out_channels: int = 1,
        num_scales: int = 4,
    ) -> None:
        super().__init__()
        if len(num_ch_enc) != len(feature_strides) or not num_ch_enc:
            raise ValueError("num_ch_enc, feature_strides: must be non-empty and the same length")
        levels = round(math.log2(feature_strides[-1]))
        if 2**levels != feature_strides[-1] or len(channels) != levels:
            raise ValueError(
                f"channels: expected log2({feature_strides[-1]}) = {levels} widths, got {len(channels)}"
            )
        if not 1 <= num_scales <= levels + 1:
            raise ValueError(f"num_scales: must be in [1, {levels + 1}], got {num_scales}")
        skip_ch = {s: c for s, c in zip(feature_strides[:-1], num_ch_enc[:-1])}
        self.skip_index = [feature_strides.index(2**i) if 2**i in skip_ch else -1 for i in range(levels)]
        self.num_scales = num_scales
        self.up = nn.ModuleList()  # deepest level first: output strides 2^(levels-1) .. 1
        self.fuse = nn.ModuleList()
        c_prev = num_ch_enc[-1]
        for i in reversed(range(levels)):
            self.up.append(ConvELU(c_prev, channels[i]))
            self.fuse.append(ConvELU(channels[i] + skip_ch.get(2**i, 0), channels[i]))
            c_prev = channels[i]
        self.heads = nn.ModuleList(conv3x3(channels[s], out_channels) for s in range(num_scales))

    def forward(self, features: Sequence[torch.Tensor], num_scales: int | None = None) -> list[torch.Tensor]:
        """Sigmoid maps, finest first (see :meth:`logits` for ``num_scales``)."""
        return [torch.sigmoid(x) for x in self.logits(features, num_scales)]

    def logits(self, features: Sequence[torch.Tensor], num_scales: int | None = None) -> list[torch.Tensor]:
        """The heads' pre-sigmoid outputs, finest first (for losses that must not saturate).

        ``num_scales`` (default: all the decoder has) runs only the finest that many heads:
        inference needs scale 0 alone, and the coarse heads would be computed for nothing.
        """
        wanted = self.num_scales if num_scales is None else num_scales
        if not 1 <= wanted <= self.num_scales:
            raise ValueError(f"num_scales: must be in [1, {self.num_scales}], got {num_scales}")
        levels = len(self.up)
        x = features[-1]
        coarse_first: list[torch.Tensor] = []
        for k in range(levels):
            i = levels - 1 - k  # output stride 2^i
            x = F.interpolate(self.up[k](x), scale_factor=2.0, mode="nearest")
            if self.skip_index[i] >= 0:
                x = torch.cat((x, features[self.skip_index[i]]), dim=1)
            x = self.fuse[k](x)
            if i < wanted:
                coarse_first.append(self.heads[i](x))
        return coarse_first[::-1]
