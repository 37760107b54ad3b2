"""The network forward behind :func:`models.predict.predict`: torch, or an exported graph.

A *runtime* maps a batch of images to the GfM's finest gamma map and its road normal and
nothing else; resizing, the closed forms and the invalid-pixel rule stay in
:func:`models.predict.predict`, so every runtime yields the same :class:`~models.predict.Prediction`
layout. :class:`TorchRuntime` runs the ``nn.Module`` (the path on GPU and for adaptation);
:class:`models.onnx_runtime.OnnxRuntime` runs the same network exported to ONNX on
ONNX Runtime (the service's default on CPU).

Convention:
    input ``(B, 3, H, W)`` float32 RGB in ``[0, 1]`` on the CPU; outputs ``gamma``
    ``(B, 1, H, W)`` float32 (dimensionless) and ``normal`` ``(B, 3)`` float32 unit vectors
    (camera frame, up), both torch tensors.

Example:
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> rt = TorchRuntime(GfM(GfMConfig(width=64, height=32)))
    >>> gamma, normal = rt.forward(torch.rand(2, 3, 32, 64))
    >>> tuple(gamma.shape), tuple(normal.shape)
    ((2, 1, 32, 64), (2, 3))
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn

from models.config import GfMConfig
from models.gfm import GfM

__all__ = ["GfmRuntime", "TorchRuntime", "eval_forward"]


@runtime_checkable
class GfmRuntime(Protocol):
    """What :func:`models.predict.predict` needs from a GfM forward.

    Attributes:
        config: the network's config (gamma range, nominal input size).
        name: ``"torch"``, ``"onnx"``, ... (reported by benchmarks and the service).
        fixed_size: ``(width, height)`` the runtime is built for, or None for any multiple of 32.
    """

    config: GfMConfig
    name: str
    fixed_size: tuple[int, int] | None

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 3, H, W)`` -> gamma ``(B, 1, H, W)``, normal ``(B, 3)``."""
        ...


def eval_forward(model: nn.Module, x: torch.Tensor) -> Any:
    """``model(x, num_scales=1)`` in eval and inference mode (the module's mode is restored
    after), channels-last, on the module's own device: the serving forward of any network."""
    device = next(model.parameters()).device
    x = x.to(device).contiguous(memory_format=torch.channels_last)
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            return model(x, num_scales=1)
    finally:
        model.train(was_training)


class TorchRuntime:
    """The ``nn.Module`` itself: eval mode for the call (restored after), inference mode,
    channels-last input, on the model's own device (outputs come back on that device).

    Args:
        model: a :class:`~models.gfm.GfM`; its parameters may live on any device.
    """

    name = "torch"
    fixed_size = None

    def __init__(self, model: GfM) -> None:
        self.model = model
        self.config = model.config

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = eval_forward(self.model, x)
        return out.gamma[0].float(), out.normal.float()
