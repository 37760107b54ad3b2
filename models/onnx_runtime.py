"""A GfM exported to ONNX and run on ONNX Runtime (CPU): the :class:`~models.runtime.GfmRuntime`
the service serves with on CPU.

The graph is the inference forward of :class:`~models.gfm.GfM` (encoder, finest decoder head,
sigmoid -> gamma map, normal head), exported with ``torch.onnx.export(dynamo=True)`` for a
fixed ``(H, W)`` and a dynamic batch. Its maps match the torch forward to about 1e-6 in gamma
(``tests/models/test_onnx_runtime.py`` holds them to 1e-4). Exported files are cached by a
caller's key (the checkpoint's sha256) and the input size: :func:`cached_onnx`.

Example:
    >>> from models.config import GfMConfig
    >>> from models.gfm import GfM
    >>> import tempfile
    >>> model = GfM(GfMConfig(encoder="effnet-lite0", width=64, height=32))
    >>> path = cached_onnx(model, "doc", 64, 32, Path(tempfile.mkdtemp()))   # doctest: +SKIP
    >>> OnnxRuntime(path, model.config).forward(torch.rand(2, 3, 32, 64))[0].shape  # doctest: +SKIP
    torch.Size([2, 1, 32, 64])
"""

from __future__ import annotations

import contextlib
import io
import os
import threading
import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from torch import nn

from models.checks import GeometryInputError
from models.config import INPUT_MULTIPLE, GfMConfig
from models.gfm import GfM

__all__ = ["INPUT_NAME", "OPSET", "OUTPUT_NAMES", "OnnxRuntime", "cached_onnx", "check_export_size", "export_onnx", "export_to", "onnx_file_name",
           "session_options"]

OPSET = 18
INPUT_NAME, OUTPUT_NAMES = "image", ("gamma", "normal")  # every exported graph's input and outputs
_EXPORT_LOCK = threading.Lock()  # torch.export is not safe to run from two threads at once


class _InferenceForward(nn.Module):
    """``(B, 3, H, W) -> (gamma (B, 1, H, W), normal (B, 3))``: what gets exported."""

    def __init__(self, model: GfM) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.model(x, num_scales=1)
        return out.gamma[0], out.normal


def onnx_file_name(key: str, width: int, height: int) -> str:
    """``{key}-{width}x{height}.onnx``: one file per checkpoint and input size."""
    return f"{key}-{width}x{height}.onnx"


def export_onnx(model: GfM, width: int, height: int, path: Path) -> Path:
    """Export ``model``'s inference forward at ``width x height`` (dynamic batch) to ``path``.

    The model is exported as float32 on the CPU from a copy of its weights, so the caller's
    module (mode, device, dtype) is untouched. The file appears atomically.

    Raises:
        GeometryInputError: a size that is not a positive multiple of 32.
    """
    check_export_size(width, height)
    copy = GfM(model.config)
    copy.load_state_dict({k: v.detach().float().cpu() for k, v in model.state_dict().items()})
    example = torch.rand(2, 3, height, width)  # batch 2: torch.export specialises sizes 0 and 1
    return export_to(_InferenceForward(copy.eval()), (example,), [INPUT_NAME],
                     ({0: torch.export.Dim("batch", min=1, max=1024)},), path)


def check_export_size(width: int, height: int) -> None:
    """Raise GeometryInputError unless ``width x height`` is a size the networks take."""
    if width <= 0 or height <= 0 or width % INPUT_MULTIPLE or height % INPUT_MULTIPLE:
        raise GeometryInputError(f"size: width and height must be positive multiples of {INPUT_MULTIPLE}, "
                                 f"got {width}x{height}")


def export_to(module: nn.Module, args: tuple, input_names: list[str], dynamic_shapes: tuple, path: Path) -> Path:
    """``torch.onnx.export`` (dynamo, :data:`OPSET`, outputs gamma and normal) of ``module`` on
    ``args``, saved as one self-contained file (weights inside) that appears atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with _EXPORT_LOCK, warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), torch.no_grad():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(module, args, dynamo=True, opset_version=OPSET, input_names=input_names,
                                    output_names=list(OUTPUT_NAMES), verbose=False, dynamic_shapes=dynamic_shapes)
    program.save(str(tmp), external_data=False)
    os.replace(tmp, path)
    return path


def cached_onnx(model: GfM, key: str, width: int, height: int, cache_dir: Path) -> Path:
    """The exported graph of ``model`` at ``width x height`` under ``cache_dir``, exported once.

    Args:
        key: identifies the weights (the service passes the checkpoint's sha256).
    """
    path = cache_dir / onnx_file_name(key, width, height)
    if not path.exists():
        export_onnx(model, width, height, path)
    return path


def session_options(threads: int | None) -> ort.SessionOptions:
    """Every graph's session: full graph optimisation, ``threads`` intra-op threads (None: one
    per core), one inter-op thread."""
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.inter_op_num_threads = 1
    if threads is not None:
        options.intra_op_num_threads = threads
    return options


class OnnxRuntime:
    """An exported GfM on ONNX Runtime's CPU provider (thread-safe: sessions allow concurrent runs).

    Args:
        path: an ``.onnx`` file written by :func:`export_onnx`.
        config: the exported model's config.
        threads: intra-op threads (None: ONNX Runtime's default, one per core).
    """

    name = "onnx"

    def __init__(self, path: Path, config: GfMConfig, threads: int | None = None) -> None:
        self.session = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
        self.config = config
        self.path = path
        _, _, height, width = self.session.get_inputs()[0].shape
        self.fixed_size: tuple[int, int] | None = (int(width), int(height))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if tuple(x.shape[-2:]) != (self.fixed_size[1], self.fixed_size[0]):
            raise GeometryInputError(f"image: this ONNX graph runs at {self.fixed_size[0]}x{self.fixed_size[1]}, "
                                     f"got {x.shape[-1]}x{x.shape[-2]}")
        feed = np.ascontiguousarray(x.detach().float().cpu().numpy())
        gamma, normal = self.session.run(list(OUTPUT_NAMES), {INPUT_NAME: feed})
        return torch.from_numpy(gamma), torch.from_numpy(normal)
