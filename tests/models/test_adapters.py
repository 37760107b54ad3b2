"""Adapter versions (models.adapters) and the shared-base runtime (models.adapter_runtime):
what an adapter holds, its file round trip and refusals, merging, and a forward of many
adapters on one base that equals each merged network's own forward."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from models.adapter_runtime import AdapterRuntime, MixedBatchRuntime, SharedBase
from models.adapters import (
    NORMAL_HEAD_PARAMETERS,
    AdapterError,
    AdaptMode,
    adapter_bytes,
    adapter_parameter_names,
    is_adapter,
    load_adapter,
    merge_adapter,
    set_trainable,
)
from models.checkpoint import AdapterCheckpointError, NonFiniteWeightsError, checkpoint_bytes, load_checkpoint
from models.config import GfMConfig
from models.gfm import GfM
from models.predict import for_inference
from models.runtime import TorchRuntime

SHA = "0123456789abcdef" * 4


def _base() -> GfM:
    torch.manual_seed(0)
    base = GfM(GfMConfig(encoder="effnet-lite0", width=128, height=64)).eval()
    with torch.no_grad():  # non-trivial BatchNorm statistics, so that folding them is tested
        for m in base.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    return base


def _tuned(base: GfM, seed: int, gamma_max: float | None = None) -> GfM:
    """``base`` with every adapter parameter moved (and optionally another gamma range)."""
    config = base.config if gamma_max is None else dataclasses.replace(base.config, gamma_max=gamma_max)
    tuned = GfM(config).eval()
    tuned.load_state_dict(base.state_dict())
    g = torch.Generator().manual_seed(seed)
    names = adapter_parameter_names(tuned)
    with torch.no_grad():
        for name, p in tuned.named_parameters():
            if name in names:
                p.add_(0.1 * torch.randn(p.shape, generator=g))
    return tuned


def test_an_adapter_holds_the_affines_biases_and_normal_output_only():
    base = _base()
    names = adapter_parameter_names(base)
    assert "encoder._bn0.weight" in names and "encoder._bn0.bias" in names
    assert "decoder.heads.0.bias" in names and set(NORMAL_HEAD_PARAMETERS) <= names
    assert not any(n.endswith(("running_mean", "running_var")) for n in names)
    assert "encoder._conv_stem.weight" not in names and "normal_head.pool.key.weight" not in names
    count = sum(p.numel() for n, p in base.named_parameters() if n in names)
    total = sum(p.numel() for p in base.parameters())
    assert count < 0.01 * total
    assert set_trainable(base, AdaptMode.adapter) == count
    assert {n for n, p in base.named_parameters() if p.requires_grad} == names
    assert set_trainable(base, AdaptMode.full) == total


def test_adapter_file_round_trip_and_merge():
    base = _base()
    tuned = _tuned(base, 1, gamma_max=3.0)
    blob = adapter_bytes(tuned, SHA, {"job_id": 7})
    assert blob == adapter_bytes(tuned, SHA, {"job_id": 7})  # deterministic
    assert len(blob) < len(checkpoint_bytes(tuned, {})) / 20
    assert is_adapter(blob) and not is_adapter(checkpoint_bytes(base, {}))
    adapter = load_adapter(blob)
    assert adapter.base_sha256 == SHA and adapter.provenance == {"job_id": 7} and adapter.config.gamma_max == 3.0
    merged = merge_adapter(base, adapter)
    for name, value in tuned.state_dict().items():
        assert torch.equal(merged.state_dict()[name], value), name
    assert merged.config == tuned.config


def test_adapter_files_are_refused_where_they_do_not_fit():
    base = _base()
    blob = adapter_bytes(_tuned(base, 1), SHA, {})
    with pytest.raises(AdapterCheckpointError, match="adapter"):
        load_checkpoint(blob)  # half a network is never built
    with pytest.raises(AdapterError, match="whole network"):
        load_adapter(checkpoint_bytes(base, {}))
    with pytest.raises(AdapterError, match="base_sha256"):
        adapter_bytes(base, "not-a-digest", {})
    other = GfM(GfMConfig(encoder="effnet-lite0", width=96, height=64)).eval()
    with pytest.raises(AdapterError, match="made for"):
        merge_adapter(other, load_adapter(blob))
    bad = _tuned(base, 2)
    with torch.no_grad():
        bad.encoder._bn0.bias[0] = float("nan")
    with pytest.raises(NonFiniteWeightsError):
        adapter_bytes(bad, SHA, {})


def test_shared_base_serves_each_adapter_as_its_merged_network():
    base = _base()
    tuned = [_tuned(base, 1), _tuned(base, 2, gamma_max=3.0)]
    adapters = [load_adapter(adapter_bytes(t, SHA, {})) for t in tuned]
    shared = SharedBase(for_inference(base))
    assert shared.net.encoder._conv_stem.weight is base.encoder._conv_stem.weight  # the base is not copied
    prepared = [shared.prepare(a) for a in adapters] + [shared.prepare(None)]
    references = [for_inference(merge_adapter(base, a)) for a in adapters] + [for_inference(_base())]
    x = torch.rand(3, 3, 64, 128)
    ref = [TorchRuntime(m).forward(x[i:i + 1]) for i, m in enumerate(references)]
    gamma, normal = MixedBatchRuntime(tuple(AdapterRuntime(shared, p) for p in prepared)).forward(x)  # one forward
    for i, (g_ref, n_ref) in enumerate(ref):
        assert torch.allclose(gamma[i:i + 1], g_ref, atol=1e-5, rtol=1e-5), (i, (gamma[i:i + 1] - g_ref).abs().max())
        assert torch.allclose(normal[i:i + 1], n_ref, atol=1e-5), i
    assert not torch.allclose(gamma[0], gamma[1], atol=1e-3)  # the adapters do differ
    one, _ = AdapterRuntime(shared, prepared[1]).forward(x[1:2])
    assert torch.allclose(one, gamma[1:2], atol=1e-5)
    assert float(gamma[1].max()) <= 3.0 + 1e-5  # sample 1's own gamma range


def test_a_mixed_batch_needs_one_shared_base():
    base = _base()
    a, b = SharedBase(base), SharedBase(base)
    mixed = MixedBatchRuntime((AdapterRuntime(a, a.prepare(None)), AdapterRuntime(b, b.prepare(None))))
    with pytest.raises(ValueError, match="one shared base"):
        mixed.forward(torch.rand(2, 3, 64, 128))
