"""Which runtime a version serves with: the auto policy and the export cache on disk."""

from __future__ import annotations

from pathlib import Path

import pytest

from gfm_service.services.runtimes import ONNX_FASTER_ENCODERS, OnnxExports, use_onnx
from gfm_service.settings import Settings
from models.config import GfMConfig
from models.gfm import GfM
from models.onnx_runtime import onnx_file_name


def test_auto_exports_only_the_encoders_onnx_runtime_is_faster_for(tmp_path: Path) -> None:
    auto = OnnxExports(tmp_path, threads=1, encoders=ONNX_FASTER_ENCODERS)
    assert auto.wants(GfMConfig(encoder="effnet-lite0")) and not auto.wants(GfMConfig(encoder="lite-mono-8m"))
    assert OnnxExports(tmp_path, threads=1).wants(GfMConfig(encoder="lite-mono-8m"))
    assert not use_onnx("torch")
    assert Settings.model_fields["runtime"].default == "auto"  # the tests themselves run with GFM_RUNTIME=torch


def test_a_missing_or_unreadable_export_is_not_served(tmp_path: Path) -> None:
    model = GfM(GfMConfig(encoder="effnet-lite0", width=128, height=64))
    exports = OnnxExports(tmp_path, threads=1)
    assert exports.ready(model, "abc", (128, 64)) is None
    bad = tmp_path / onnx_file_name("abc", 128, 64)
    bad.write_bytes(b"not an onnx graph")
    assert exports.ready(model, "abc", (128, 64)) is None
    assert not bad.exists()  # deleted, so the next load exports again


@pytest.mark.slow
def test_export_now_replaces_an_unreadable_file_on_disk(tmp_path: Path) -> None:
    model = GfM(GfMConfig(encoder="effnet-lite0", width=128, height=64)).eval()
    bad = tmp_path / onnx_file_name("abc", 128, 64)
    bad.write_bytes(b"not an onnx graph")  # e.g. a copy cut short
    runtime = OnnxExports(tmp_path, threads=1).export_now(model, "abc", (128, 64))
    assert runtime.name == "onnx" and bad.stat().st_size > 1000
