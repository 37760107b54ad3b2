"""Gamma-from-Mono network: encoder, multi-scale gamma decoder and global normal head.

``image -> encoder -> SigmoidDecoder -> gamma_from_sigmoid`` gives gamma at 4 scales;
``encoder bottleneck -> NormalHead`` gives one road normal per image (paper sec. 3.2).

Convention:
    input ``(B, 3, H, W)`` RGB float in ``[0, 1]``, ``H`` and ``W`` multiples of 32;
    gamma = h / d (0 on the road, > 0 above it); ``normal`` is a unit vector in the
    OpenCV camera frame pointing up, away from the road (see ``docs/METHOD.md``).

Example:
    >>> model = GfM(GfMConfig()).eval()
    >>> out = model(torch.rand(1, 3, 64, 96))
    >>> [g.shape[-2:] for g in out.gamma], out.normal.shape
    ([torch.Size([64, 96]), torch.Size([32, 48]), torch.Size([16, 24]), torch.Size([8, 12])], torch.Size([1, 3]))
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from models.checks import GeometryInputError, check_float, check_shape
from models.config import INPUT_MULTIPLE, GfMConfig
from models.encoders import build_decoder, build_encoder
from models.gamma_map import gamma_from_sigmoid
from models.normal_head import NormalHead

__all__ = ["GfM", "GfMOutput", "NUM_SCALES", "check_image"]

NUM_SCALES = 4
"""Output scales 0..3; scale ``s`` has resolution ``(H / 2^s, W / 2^s)``."""


@dataclass(frozen=True)
class GfMOutput:
    """Outputs of :class:`GfM` for a batch.

    Attributes:
        gamma: ``NUM_SCALES`` tensors ``(B, 1, H / 2^s, W / 2^s)``, scale 0 (full res) first.
        sigmoid: the decoder's sigmoid maps the gammas come from, same shapes.
        normal: ``(B, 3)`` unit road normals (camera frame, up).
        logits: the pre-sigmoid maps (``sigmoid = torch.sigmoid(logits)``), same shapes;
            supervised losses use them so that a saturated sigmoid still gets gradient.
    """

    gamma: list[torch.Tensor]
    sigmoid: list[torch.Tensor]
    normal: torch.Tensor
    logits: list[torch.Tensor] | None = None


def check_image(image: torch.Tensor, name: str = "image", channels: int = 3) -> None:
    """Check a network input: ``(B, channels, H, W)`` float, ``H`` and ``W`` multiples of 32."""
    check_shape(image, ["B", str(channels), "H", "W"], name)
    check_float(image, name)
    h, w = image.shape[-2:]
    if h % INPUT_MULTIPLE or w % INPUT_MULTIPLE:
        raise GeometryInputError(
            f"{name}: height and width must be multiples of {INPUT_MULTIPLE}, got {h}x{w}"
        )


class GfM(nn.Module):
    """Gamma-from-Mono model built from a :class:`~models.config.GfMConfig`.

    Args:
        config: encoder name, gamma range, alpha and nominal input size.

    Shape:
        ``forward((B, 3, H, W)) -> GfMOutput``; any ``H, W`` that are multiples of 32.
    """

    def __init__(self, config: GfMConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = build_encoder(config.encoder)
        self.decoder = build_decoder(self.encoder, config.encoder, NUM_SCALES)
        self.normal_head = NormalHead(self.encoder.num_ch_enc[-1])

    def forward(self, image: torch.Tensor, num_scales: int = NUM_SCALES) -> GfMOutput:
        """All ``NUM_SCALES`` gamma maps (training), or only the finest ``num_scales``
        (``1`` at inference: :func:`models.predict.predict`)."""
        check_image(image)
        features = self.encoder(image)
        logits = self.decoder.logits(features, num_scales)
        sigmoid = [torch.sigmoid(x) for x in logits]
        gamma_range = self.config.gamma_range
        gamma = [gamma_from_sigmoid(s, gamma_range, self.config.alpha) for s in sigmoid]
        return GfMOutput(gamma=gamma, sigmoid=sigmoid, normal=self.normal_head(features[-1]), logits=logits)
