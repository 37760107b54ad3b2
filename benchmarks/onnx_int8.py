"""Int8 static quantisation of a GfM's encoder in an exported ONNX graph (measurement only).

QDQ format, per-channel int8 weights, uint8 activations calibrated (min/max) on rendered
frames of the base-training domains; only the encoder's Conv/MatMul/Gemm nodes (those the
exporter names under ``.encoder``) are quantised, the decoder and normal head stay float32.
The speed benchmark reports its speed and its gamma error against the float32 graph; it is
not a runtime the service offers.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import onnx
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

from adaptation.synthetic.domains import render_clip
from models.images import image_tensor

__all__ = ["CALIBRATION_DOMAINS", "calibration_frames", "encoder_nodes", "quantize_encoder_int8"]

CALIBRATION_DOMAINS = ("kitti-like", "urban-curbs", "suburban-slopes", "rural-rough-pitched")


def calibration_frames(width: int, height: int, per_domain: int = 3, seed: int = 5) -> list[np.ndarray]:
    """``(1, 3, H, W)`` float32 frames of the training domains (never the held-out ones)."""
    return [image_tensor(f.image).numpy() for d in CALIBRATION_DOMAINS
            for f in render_clip(d, per_domain, seed=seed, width=width, height=height)]


def encoder_nodes(model: onnx.ModelProto) -> list[str]:
    """Names of the encoder's Conv/MatMul/Gemm nodes (from the exporter's ``namespace`` metadata)."""
    return [n.name for n in model.graph.node if n.op_type in ("Conv", "MatMul", "Gemm")
            and any(p.key == "namespace" and ".encoder" in p.value for p in n.metadata_props)]


class _Frames(CalibrationDataReader):
    def __init__(self, frames: list[np.ndarray]) -> None:
        self._it: Iterator[np.ndarray] = iter(frames)

    def get_next(self) -> dict[str, np.ndarray] | None:
        x = next(self._it, None)
        return None if x is None else {"image": x}


def quantize_encoder_int8(src: Path, dst: Path, frames: list[np.ndarray]) -> int:
    """Write the int8-encoder graph of ``src`` to ``dst``; returns how many nodes were quantised."""
    pre = dst.with_name(dst.stem + "-pre.onnx")
    quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
    nodes = encoder_nodes(onnx.load(str(src)))
    quantize_static(str(pre), str(dst), _Frames(frames), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, nodes_to_quantize=nodes)
    pre.unlink()
    return len(nodes)
