"""Depth-only baseline: the GfM encoder with a Monodepth2 disparity head at 4 scales.

Used for the "depth vs gamma" comparisons; it has no normal head and no gamma map.

Convention:
    ``depth`` is z-depth in the network's unit (metres once scaled), from Monodepth2's
    ``disp_to_depth``: ``1 / depth = 1 / max_depth + (1 / min_depth - 1 / max_depth) * disp``.

Example:
    >>> net = DepthNet(DepthNetConfig()).eval()
    >>> out = net(torch.rand(1, 3, 64, 96))
    >>> out.depth[0].shape, bool(out.depth[0].min() >= 0.1)
    (torch.Size([1, 1, 64, 96]), True)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from models.config import DepthNetConfig
from models.encoders import build_decoder, build_encoder
from models.gfm import NUM_SCALES, check_image

__all__ = ["DepthNet", "DepthNetOutput", "disp_to_depth"]


def disp_to_depth(disp: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Monodepth2 ``disp_to_depth``: sigmoid disparity ``[0, 1]`` to depth ``[min, max]``.

    Args:
        disp: any shape, values in ``[0, 1]``.
        min_depth: depth at ``disp = 1``.
        max_depth: depth at ``disp = 0``.

    Return:
        depth, same shape.
    """
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    return 1.0 / (min_disp + (max_disp - min_disp) * disp)


@dataclass(frozen=True)
class DepthNetOutput:
    """Outputs of :class:`DepthNet`.

    Attributes:
        disparity: ``NUM_SCALES`` sigmoid maps ``(B, 1, H / 2^s, W / 2^s)`` in ``(0, 1)``
            (Monodepth2's ``disp``, used by its smoothness loss), scale 0 first.
        depth: the matching depths, in ``[min_depth, max_depth]``.
    """

    disparity: list[torch.Tensor]
    depth: list[torch.Tensor]


class DepthNet(nn.Module):
    """Depth baseline built from a :class:`~models.config.DepthNetConfig`.

    Shape:
        ``forward((B, 3, H, W)) -> DepthNetOutput``; ``H, W`` multiples of 32.
    """

    def __init__(self, config: DepthNetConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = build_encoder(config.encoder)
        self.decoder = build_decoder(self.encoder, config.encoder, NUM_SCALES)

    def forward(self, image: torch.Tensor, num_scales: int = NUM_SCALES) -> DepthNetOutput:
        """Depth at all ``NUM_SCALES`` (training) or the finest ``num_scales`` (inference)."""
        check_image(image)
        disparity = self.decoder(self.encoder(image), num_scales)
        depth = [disp_to_depth(d, self.config.min_depth, self.config.max_depth) for d in disparity]
        return DepthNetOutput(disparity=disparity, depth=depth)
