"""One ONNX graph per base that serves every adapter on it: the adapter's values are inputs.

:func:`export_shared_onnx` exports :meth:`models.adapter_runtime.SharedBase.forward_values`
of one adapter (every sample of a batch through it) at a fixed ``(H, W)`` with a dynamic
batch. The base's kernels, BatchNorm layers and projections are the graph's initializers; the
adapter's tensors (:attr:`PreparedAdapter.values`: conv biases, the LoRA factors, the normal
head's query, biases and output layer, the gamma range) are graph inputs, so one file and
one ONNX Runtime session serve any number of cameras, and a camera's first request needs no
export. :class:`OnnxSharedBase` is what :attr:`SharedBase.graph` holds once the export is
loaded; a batch of different adapters runs once per adapter (``SharedBase.forward``).

Its maps match the torch forward of the same adapter to float rounding
(``tests/models/test_onnx_adapters.py``: 1e-5 in gamma on a random image).

Example:
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> from models.adapter_runtime import SharedBase
    >>> import tempfile
    >>> shared = SharedBase(GfM(GfMConfig(encoder="effnet-lite0", width=96, height=64)).eval())
    >>> path = export_shared_onnx(shared, 96, 64, Path(tempfile.mkdtemp()) / "b.onnx")   # doctest: +SKIP
    >>> OnnxSharedBase(path).forward(torch.rand(2, 3, 64, 96), shared.prepare(None))[0].shape  # doctest: +SKIP
    torch.Size([2, 1, 64, 96])
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from models.adapter_runtime import PreparedAdapter, SharedBase
from models.checks import GeometryInputError
from models.onnx_runtime import INPUT_NAME, OUTPUT_NAMES, check_export_size, export_to, session_options

__all__ = ["OnnxSharedBase", "export_shared_onnx", "shared_onnx_file_name"]



def shared_onnx_file_name(base_sha256: str, width: int, height: int) -> str:
    """``{sha256}-adapters-{W}x{H}.onnx``: beside the base's own export, never confused with it."""
    return f"{base_sha256}-adapters-{width}x{height}.onnx"


def _value_names(keys: list[str]) -> list[str]:
    """ONNX input names of the adapter's values, in sorted key order (the graph's contract)."""
    return [f"adapter.{k}" for k in keys]


class _SharedForward(nn.Module):
    """``(image (B, 3, H, W), values) -> (gamma (B, 1, H, W), normal (B, 3))``, ``values`` in
    sorted key order without a batch axis: what gets exported."""

    def __init__(self, shared: SharedBase, keys: list[str]) -> None:
        super().__init__()
        self.net = shared.net  # registered, so the base's tensors become the graph's initializers
        self.shared = [shared]  # in a list: not a submodule
        self.keys = keys

    def forward(self, x: torch.Tensor, values: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        batch = {k: v.unsqueeze(0).expand(x.shape[0], *v.shape) for k, v in zip(self.keys, values)}
        return self.shared[0].forward_values(x, batch, same=True)


def export_shared_onnx(shared: SharedBase, width: int, height: int, path: Path) -> Path:
    """Export ``shared``'s one-adapter forward at ``width x height`` (dynamic batch) to ``path``
    (atomically). The base's tensors must be float32 on the CPU (the service's are).

    Raises:
        GeometryInputError: a size that is not a positive multiple of 32.
    """
    check_export_size(width, height)
    example = shared.prepare(None)
    keys = sorted(example.values)
    image = torch.rand(2, 3, height, width)  # batch 2: torch.export specialises sizes 0 and 1
    values = [example.values[k].clone() for k in keys]  # the base's values alias its parameters: no aliased inputs
    dynamic = ({0: torch.export.Dim("batch", min=1, max=1024)}, [{} for _ in keys])  # (image, values)
    return export_to(_SharedForward(shared, keys).eval(), (image, values), [INPUT_NAME, *_value_names(keys)], dynamic, path)


class OnnxSharedBase:
    """:func:`export_shared_onnx`'s graph on ONNX Runtime's CPU provider: an
    :class:`models.adapter_runtime.AdapterGraph` (thread-safe: sessions allow concurrent runs).

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads (None: ONNX Runtime's default, one per core).
    """

    def __init__(self, path: Path, threads: int | None = None) -> None:
        self.session = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
        self.path = path
        inputs = self.session.get_inputs()
        _, _, height, width = inputs[0].shape
        self.fixed_size: tuple[int, int] = (int(width), int(height))
        # adapter value key -> graph input name, read once (not re-sorted on every request)
        self._keys = {i.name[len("adapter."):]: i.name for i in inputs[1:]}

    def forward(self, x: torch.Tensor, adapter: PreparedAdapter) -> tuple[torch.Tensor, torch.Tensor]:
        """Gamma ``(B, 1, H, W)`` and normal ``(B, 3)`` of ``x`` through ``adapter``."""
        if tuple(x.shape[-2:]) != (self.fixed_size[1], self.fixed_size[0]):
            raise GeometryInputError(f"image: this ONNX graph runs at {self.fixed_size[0]}x{self.fixed_size[1]}, "
                                     f"got {x.shape[-1]}x{x.shape[-2]}")
        feed = {INPUT_NAME: np.ascontiguousarray(x.detach().float().cpu().numpy())}
        if adapter.values.keys() != self._keys.keys():
            raise ValueError("adapter: its values are not the inputs this graph was exported with")
        feed.update((name, adapter.values[key].numpy()) for key, name in self._keys.items())
        gamma, normal = self.session.run(list(OUTPUT_NAMES), feed)
        return torch.from_numpy(gamma), torch.from_numpy(normal)
