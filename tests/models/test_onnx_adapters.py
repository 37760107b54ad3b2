"""One ONNX graph per base serves every adapter on it: the maps equal the torch shared base's
for one adapter, for a batch of different adapters (each with its own gamma range), and the
base itself; another input size falls back to torch; a graph refuses what it was not built for."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from models.adapter_runtime import SharedBase
from models.adapters import adapter_bytes, extract_adapter, load_adapter, perturbed
from models.checks import GeometryInputError
from models.config import GfMConfig
from models.gfm import GfM
from models.onnx_adapters import OnnxSharedBase, export_shared_onnx, shared_onnx_file_name

W, H = 96, 64


@pytest.fixture(scope="module")
def shared_and_graph(tmp_path_factory: pytest.TempPathFactory) -> tuple[SharedBase, OnnxSharedBase]:
    torch.manual_seed(0)
    shared = SharedBase(GfM(GfMConfig(encoder="effnet-lite0", width=W, height=H)).eval())
    path = tmp_path_factory.mktemp("onnx") / shared_onnx_file_name("ab" * 32, W, H)
    return shared, OnnxSharedBase(export_shared_onnx(shared, W, H, path), threads=1)


def _adapter(shared: SharedBase, seed: int, gamma_max: float | None = None):  # noqa: ANN202
    tuned = perturbed(shared.base, seed)
    config = tuned.config if gamma_max is None else dataclasses.replace(tuned.config, gamma_max=gamma_max)
    return shared.prepare(load_adapter(adapter_bytes(extract_adapter(tuned), config, "ab" * 32, {})))


def test_the_graph_gives_the_torch_maps_of_each_adapter(shared_and_graph) -> None:  # noqa: ANN001
    shared, graph = shared_and_graph
    a, b, base = _adapter(shared, 1), _adapter(shared, 2, gamma_max=0.8), shared.prepare(None)
    x = torch.rand(4, 3, H, W, generator=torch.Generator().manual_seed(3))
    x[3] = x[0]
    batch = [a, b, base, a]
    shared.graph = None
    torch_gamma, torch_normal = shared.forward(x, batch)
    shared.graph = graph
    try:
        onnx_gamma, onnx_normal = shared.forward(x, batch)
        single_gamma, _ = shared.forward(x[:1], [a])
    finally:
        shared.graph = None
    assert torch.allclose(onnx_gamma, torch_gamma, atol=1e-5) and torch.allclose(onnx_normal, torch_normal, atol=1e-5)
    assert torch.allclose(single_gamma, torch_gamma[:1], atol=1e-5)
    assert (onnx_gamma[0] - onnx_gamma[1]).abs().max() > 1e-3  # the adapters (and gamma ranges) do differ
    assert torch.equal(onnx_gamma[0], onnx_gamma[3])  # same image, same adapter: one answer wherever it sits


def test_another_size_runs_on_torch_and_the_graph_refuses_it(shared_and_graph) -> None:  # noqa: ANN001
    shared, graph = shared_and_graph
    a = _adapter(shared, 1)
    x = torch.rand(1, 3, 2 * H, 2 * W)
    expected, _ = shared.forward(x, [a])
    shared.graph = graph
    try:
        got, _ = shared.forward(x, [a])  # not the graph's size: torch
    finally:
        shared.graph = None
    assert torch.equal(got, expected)
    with pytest.raises(GeometryInputError, match="runs at 96x64"):
        graph.forward(x, a)
    foreign = dataclasses.replace(a, values={k: v for k, v in a.values.items() if k != "gamma.lo"})
    with pytest.raises(ValueError, match="not the inputs"):
        graph.forward(torch.rand(1, 3, H, W), foreign)


def test_the_export_refuses_a_size_the_network_cannot_take(shared_and_graph, tmp_path: Path) -> None:  # noqa: ANN001
    with pytest.raises(GeometryInputError, match="multiples of 32"):
        export_shared_onnx(shared_and_graph[0], 100, 64, tmp_path / "x.onnx")
