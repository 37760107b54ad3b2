"""Global road-normal head: attention pooling over the bottleneck, Linear(C, 3), L2 norm.

Paper supplement, "Global Road Normal Prediction": a learned query ``q in R^C`` scores
every bottleneck location, ``a_ij = softmax_ij(q . k_ij / sqrt(C))``, the descriptor is
``g = sum_ij a_ij v_ij``, and ``n = normalize(W g + b)``. Keys and values are linear
projections of the ``C``-channel features.

Convention:
    ``n`` is a unit vector in the OpenCV camera frame pointing up, away from the road;
    a level camera has ``n ~ [0, -1, 0]``. The Linear bias is initialised to
    ``[0, -1, 0]`` and its weight near zero, so the untrained head already outputs the
    level-camera normal (stable start for the normal and homography terms).

Example:
    >>> head = NormalHead(224)
    >>> n = head(torch.rand(2, 224, 6, 20))
    >>> n.shape, bool(torch.allclose(n.norm(dim=1), torch.ones(2)))
    (torch.Size([2, 3]), True)
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from models.checks import check_shape
from models.geometry import LEVEL_NORMAL

__all__ = ["AttentionPool2d", "NormalHead"]


class AttentionPool2d(nn.Module):
    """Pool ``(B, C, H, W)`` to ``(B, C)`` with one learned query over all ``H*W`` locations.

    Args:
        channels: ``C``.

    Shape:
        ``(B, C, H, W) -> (B, C)``.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.query = nn.Parameter(torch.randn(channels) / math.sqrt(channels))
        self.key = nn.Linear(channels, channels)
        self.value = nn.Linear(channels, channels)
        self.scale = 1.0 / math.sqrt(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tokens = x.flatten(2).transpose(1, 2)  # Bx(HW)xC
        logits = self.key(tokens) @ self.query * self.scale  # Bx(HW)
        weights = logits.softmax(dim=1)
        return (weights.unsqueeze(-1) * self.value(tokens)).sum(dim=1)


class NormalHead(nn.Module):
    """Predict one unit road normal per image from bottleneck features.

    Args:
        channels: bottleneck channels ``C``.

    Shape:
        ``(B, C, H', W') -> (B, 3)``, unit length.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.pool = AttentionPool2d(channels)
        self.fc = nn.Linear(channels, 3)
        nn.init.normal_(self.fc.weight, std=1e-3)
        with torch.no_grad():
            self.fc.bias.copy_(torch.tensor(LEVEL_NORMAL))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        check_shape(features, ["B", str(self.fc.in_features), "H", "W"], "features")
        return F.normalize(self.fc(self.pool(features)), dim=1, eps=1e-6)
