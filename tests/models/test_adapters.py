"""Adapter versions (models.adapters) and the shared-base runtime (models.adapter_runtime):
what an adapter holds, training it leaves the rest of the network alone, its file round trip
and refusals, merging, and a forward of many adapters on one base that equals each merged
network's own forward."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from models.adapter_runtime import AdapterRuntime, MixedBatchRuntime, SharedBase
from models.adapters import (
    LORA_RANK,
    LORA_TARGETS,
    NORMAL_HEAD_PARAMETERS,
    AdapterError,
    AdaptMode,
    adapter_bytes,
    adapter_names,
    adapter_ready,
    check_fits,
    extract_adapter,
    is_adapter,
    load_adapter,
    lora_delta,
    merge_adapter,
    merge_lora,
    perturbed,
    set_trainable,
)
from models.checkpoint import (
    AdapterCheckpointError,
    NonFiniteWeightsError,
    checkpoint_bytes,
    load_checkpoint,
    read_tensor_shapes,
)
from models.config import GfMConfig
from models.gfm import GfM
from models.predict import for_inference
from models.runtime import TorchRuntime

SHA = "0123456789abcdef" * 4


def _base() -> GfM:
    torch.manual_seed(0)
    base = GfM(GfMConfig(encoder="effnet-lite0", width=128, height=64)).eval()
    with torch.no_grad():  # non-trivial BatchNorm statistics and biases
        for m in base.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    return base


def _tuned(base: GfM, seed: int, gamma_max: float | None = None) -> GfM:
    tuned = perturbed(base, seed, scale=0.05)
    if gamma_max is not None:
        tuned.config = dataclasses.replace(tuned.config, gamma_max=gamma_max)
    return tuned


def _file(tuned: GfM, provenance: dict | None = None) -> bytes:
    return adapter_bytes(extract_adapter(tuned), tuned.config, SHA, provenance or {})


def test_an_adapter_holds_biases_the_normal_output_and_low_rank_decoder_factors():
    base = _base()
    names = adapter_names(base)
    assert "decoder.heads.0.bias" in names and set(NORMAL_HEAD_PARAMETERS) <= set(names)
    assert {f"{t}.lora_a" for t in LORA_TARGETS} <= set(names)
    assert not any(n.startswith("encoder.") for n in names)  # nothing of the encoder: no gradient through it
    ready = adapter_ready(base)
    x = torch.rand(1, 3, 64, 128)
    assert torch.equal(ready(x).gamma[0], base(x).gamma[0])  # fresh factors: B = 0, the network unchanged
    count = set_trainable(ready, AdaptMode.adapter)
    assert {n for n, p in ready.named_parameters() if p.requires_grad} == set(names)
    assert count < 0.05 * sum(p.numel() for p in base.parameters())
    assert set_trainable(ready, AdaptMode.full) == sum(p.numel() for p in ready.parameters())


def test_merge_lora_folds_the_factors_into_the_kernels():
    base = _base()
    tuned = _tuned(base, 1)
    x = torch.rand(2, 3, 64, 128)
    with torch.no_grad():
        before = tuned(x).gamma[0]
        factors = extract_adapter(tuned)
        merged = merge_lora(tuned)
        after = merged(x).gamma[0]
    assert not hasattr(merged.get_submodule(LORA_TARGETS[0]), "lora_a") and not merged.get_submodule(LORA_TARGETS[0])._forward_hooks
    assert set(merged.state_dict()) == set(base.state_dict())  # a plain network again
    torch.testing.assert_close(after, before, atol=1e-5, rtol=1e-5)
    a, b = factors[f"{LORA_TARGETS[0]}.lora_a"], factors[f"{LORA_TARGETS[0]}.lora_b"]
    assert a.shape[0] == LORA_RANK and lora_delta(a, b).shape == base.get_submodule(LORA_TARGETS[0]).weight.shape


def test_adapter_file_round_trip_and_merge():
    base = _base()
    tuned = _tuned(base, 1, gamma_max=3.0)
    blob = _file(tuned, {"job_id": 7})
    assert blob == _file(tuned, {"job_id": 7})  # deterministic
    assert len(blob) < 1_000_000 and len(blob) < len(checkpoint_bytes(base, {})) / 10
    assert is_adapter(blob) and not is_adapter(checkpoint_bytes(base, {}))
    adapter = load_adapter(blob)
    assert adapter.base_sha256 == SHA and adapter.provenance == {"job_id": 7} and adapter.config.gamma_max == 3.0
    merged = merge_adapter(base, adapter)
    reference = merge_lora(tuned)
    for name, value in reference.state_dict().items():
        torch.testing.assert_close(merged.state_dict()[name], value, atol=1e-6, rtol=0, msg=name)
    assert merged.config == tuned.config
    again = adapter_ready(base, adapter, tuned.config)  # an adapter adapted again starts where it ended
    torch.testing.assert_close(extract_adapter(again), adapter.tensors)


def test_adapter_files_are_refused_where_they_do_not_fit():
    base = _base()
    blob = _file(_tuned(base, 1))
    with pytest.raises(AdapterCheckpointError, match="adapter"):
        load_checkpoint(blob)  # half a network is never built
    with pytest.raises(AdapterError, match="whole network"):
        load_adapter(checkpoint_bytes(base, {}))
    with pytest.raises(AdapterError, match="base_sha256"):
        adapter_bytes(extract_adapter(_tuned(base, 1)), base.config, "not-a-digest", {})
    other = GfM(GfMConfig(encoder="effnet-lite0", width=96, height=64)).eval()
    with pytest.raises(AdapterError, match="made for"):
        merge_adapter(other, load_adapter(blob))
    bad = _tuned(base, 2)
    with torch.no_grad():
        bad.get_submodule(LORA_TARGETS[0]).lora_b[0, 0] = float("nan")
    with pytest.raises(NonFiniteWeightsError):
        _file(bad)
    with pytest.raises(AdapterError, match="not adapter-ready"):
        extract_adapter(base)


def test_shared_base_serves_each_adapter_as_its_merged_network():
    base = _base()
    tuned = [_tuned(base, 1), _tuned(base, 2, gamma_max=3.0)]
    adapters = [load_adapter(_file(t)) for t in tuned]
    shared = SharedBase(for_inference(base))
    assert shared.net.encoder._conv_stem.weight is base.encoder._conv_stem.weight  # the base is not copied
    assert shared.net.get_submodule(LORA_TARGETS[0]).conv.weight is base.get_submodule(LORA_TARGETS[0]).weight
    prepared = [shared.prepare(a) for a in adapters] + [shared.prepare(None)]
    references = [for_inference(merge_adapter(base, a)) for a in adapters] + [for_inference(_base())]
    x = torch.rand(3, 3, 64, 128)
    ref = [TorchRuntime(m).forward(x[i:i + 1]) for i, m in enumerate(references)]
    gamma, normal = MixedBatchRuntime(tuple(AdapterRuntime(shared, p) for p in prepared)).forward(x)  # one forward
    for i, (g_ref, n_ref) in enumerate(ref):
        torch.testing.assert_close(gamma[i:i + 1], g_ref, atol=1e-5, rtol=1e-5, msg=f"sample {i}")
        torch.testing.assert_close(normal[i:i + 1], n_ref, atol=1e-5, rtol=1e-5, msg=f"sample {i}")
    assert not torch.allclose(gamma[0], gamma[1], atol=1e-3)  # the adapters do differ
    one, _ = AdapterRuntime(shared, prepared[1]).forward(x[1:2].expand(2, -1, -1, -1))  # a batch of one adapter
    torch.testing.assert_close(one[:1], gamma[1:2], atol=1e-5, rtol=1e-5)
    assert float(gamma[1].max()) <= 3.0 + 1e-5  # sample 1's own gamma range


def test_a_mixed_batch_needs_one_shared_base():
    base = _base()
    a, b = SharedBase(base), SharedBase(base)
    mixed = MixedBatchRuntime((AdapterRuntime(a, a.prepare(None)), AdapterRuntime(b, b.prepare(None))))
    with pytest.raises(ValueError, match="one shared base"):
        mixed.forward(torch.rand(2, 3, 64, 128))


def test_an_adapter_is_checked_against_a_base_checkpoint_header_alone():
    base = _base()
    blob = checkpoint_bytes(base, {})
    assert read_tensor_shapes(blob) == {k: tuple(v.shape) for k, v in base.state_dict().items()}
    adapter = load_adapter(_file(_tuned(base, 1)))
    check_fits(adapter, base.config, read_tensor_shapes(blob))  # fits: no error, no network built
    wrong = dataclasses.replace(adapter, tensors={**adapter.tensors, "decoder.heads.0.bias": torch.zeros(2)})
    with pytest.raises(AdapterError, match="shape"):
        check_fits(wrong, base.config, read_tensor_shapes(blob))
