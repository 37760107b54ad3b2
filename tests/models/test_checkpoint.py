"""Checkpoints: exact fp32 round trip, fp16 close, header metadata, atomic save, rejection."""

import json
import struct

import pytest
import safetensors.torch
import torch

from models.checkpoint import (
    CheckpointError,
    checkpoint_bytes,
    load_checkpoint,
    read_checkpoint_meta,
    save_checkpoint,
)
from models.config import GfMConfig
from models.gfm import GfM

PROVENANCE = {"trained_on": "synthetic", "steps": 3, "parent": None}


@pytest.fixture(scope="module")
def model() -> GfM:
    torch.manual_seed(0)
    m = GfM(GfMConfig(gamma_min=-0.5, gamma_max=2.0, height=96, width=320))
    with torch.no_grad():  # non-trivial BN statistics so buffers matter
        m.train()(torch.rand(2, 3, 64, 64))
    return m.eval()


@pytest.fixture(scope="module")
def blob(model) -> bytes:
    return checkpoint_bytes(model, PROVENANCE)


@pytest.fixture(scope="module")
def image() -> torch.Tensor:
    torch.manual_seed(1)
    return torch.rand(1, 3, 64, 96)


def forward(model, image):
    with torch.inference_mode():
        return model.eval()(image)


def test_fp32_round_trip_is_exact(model, blob, image):
    loaded = load_checkpoint(blob)
    assert loaded.config == model.config and not loaded.model.training
    a, b = forward(model, image), forward(loaded.model, image)
    assert all(torch.equal(x, y) for x, y in zip(a.gamma, b.gamma))
    assert torch.equal(a.normal, b.normal)


def test_fp16_loads_into_fp32_and_is_close(model, image):
    blob16 = checkpoint_bytes(model, PROVENANCE, dtype=torch.float16)
    loaded = load_checkpoint(blob16)
    assert loaded.meta.dtype == "float16"
    assert all(p.dtype == torch.float32 for p in loaded.model.parameters())
    a, b = forward(model, image), forward(loaded.model, image)
    torch.testing.assert_close(b.gamma[0], a.gamma[0], atol=1e-2, rtol=1e-2)
    torch.testing.assert_close(b.normal, a.normal, atol=1e-3, rtol=1e-3)


def test_metadata_from_bytes_and_file(model, blob, tmp_path):
    meta = read_checkpoint_meta(blob)
    assert meta.architecture == "gfm"
    assert meta.config == model.config.to_dict()
    assert meta.input_size == (96, 320) and meta.gamma_range == (-0.5, 2.0)
    assert meta.provenance == PROVENANCE and meta.format_version == 1
    path = save_checkpoint(tmp_path / "m.safetensors", model, PROVENANCE)
    assert read_checkpoint_meta(path) == meta
    assert path.read_bytes() == blob  # deterministic serialisation
    assert [p.name for p in tmp_path.iterdir()] == ["m.safetensors"]  # no temp leftovers
    assert load_checkpoint(str(path)).config == model.config


def test_save_replaces_existing_file(model, tmp_path):
    path = tmp_path / "m.safetensors"
    path.write_bytes(b"old")
    save_checkpoint(path, model, {"v": 2})
    assert read_checkpoint_meta(path).provenance == {"v": 2}


def _resave(blob: bytes, edit) -> bytes:
    """Re-serialise ``blob`` after ``edit(tensors, meta_dict)`` mutates its parts."""
    tensors = safetensors.torch.load(blob)
    header_len = struct.unpack("<Q", blob[:8])[0]
    meta = json.loads(json.loads(blob[8 : 8 + header_len])["__metadata__"]["gfm"])
    edit(tensors, meta)
    return safetensors.torch.save(tensors, metadata={"gfm": json.dumps(meta)})


def _set(d, key, value):
    d[key] = value


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda t, m: t["normal_head.fc.bias"].fill_(float("nan")), "inf or NaN"),
        (lambda t, m: t.pop("normal_head.fc.bias"), "missing"),
        (lambda t, m: _set(t, "extra.weight", torch.zeros(1)), "unexpected"),
        (lambda t, m: _set(t, "normal_head.fc.bias", torch.zeros(4)), "shape"),
        (lambda t, m: _set(m, "architecture", "segmenter"), "unknown architecture"),
        (lambda t, m: _set(m, "format_version", 99), "format_version"),
        (lambda t, m: _set(m["config"], "encoder", "vgg"), "encoder"),
        (lambda t, m: _set(m, "input_size", [1, 2]), "input_size"),
        (lambda t, m: m.pop("provenance"), "malformed"),
    ],
)
def test_invalid_checkpoints_are_rejected(blob, edit, match):
    with pytest.raises(CheckpointError, match=match):
        load_checkpoint(_resave(blob, edit))


@pytest.mark.parametrize(
    "data",
    [b"", b"garbage", bytes(8) + b"{}", b"\xff" * 64],
    ids=["empty", "short", "empty-header", "huge-header-length"],
)
def test_corrupt_bytes_are_rejected(data):
    with pytest.raises(CheckpointError):
        read_checkpoint_meta(data)
    with pytest.raises(CheckpointError):
        load_checkpoint(data)


def test_truncated_file_is_rejected(blob):
    with pytest.raises(CheckpointError, match="truncated"):
        load_checkpoint(blob[: len(blob) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_checkpoint(blob[:-1])


def test_plain_safetensors_without_gfm_metadata_is_rejected():
    with pytest.raises(CheckpointError, match="not a gfm checkpoint"):
        load_checkpoint(safetensors.torch.save({"w": torch.zeros(2)}))


def test_missing_file_is_a_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(tmp_path / "absent.safetensors")


def test_write_side_validation(model):
    with pytest.raises(CheckpointError, match="provenance"):
        checkpoint_bytes(model, {"bad": object()})
    with pytest.raises(CheckpointError, match="dtype"):
        checkpoint_bytes(model, {}, dtype=torch.int8)
    with pytest.raises(CheckpointError, match="no gfm config"):
        checkpoint_bytes(torch.nn.Linear(2, 2), {})
    big = GfM(GfMConfig())
    with torch.no_grad():
        big.normal_head.fc.bias.fill_(1e6)
    with pytest.raises(CheckpointError, match="not finite in float16"):
        checkpoint_bytes(big, {}, dtype=torch.float16)


def test_average_state_dicts_is_the_mean_of_floats_and_keeps_integer_buffers():
    from models.checkpoint import average_state_dicts

    a = {"w": torch.tensor([1.0, 2.0]), "n": torch.tensor(3)}
    b = {"w": torch.tensor([3.0, 6.0]), "n": torch.tensor(7)}
    mean = average_state_dicts([a, b])
    torch.testing.assert_close(mean["w"], torch.tensor([2.0, 4.0]))
    assert mean["n"].item() == 3 and mean["n"].dtype == torch.int64
    with pytest.raises(ValueError, match="architecture"):
        average_state_dicts([a, {"w": torch.zeros(3), "n": torch.tensor(1)}])


def test_weighted_average_interpolates_and_rejects_bad_weights():
    from models.checkpoint import average_state_dicts

    a = {"w": torch.tensor([1.0, 2.0]), "n": torch.tensor(3)}
    b = {"w": torch.tensor([3.0, 6.0]), "n": torch.tensor(7)}
    # WiSE-FT: a quarter of the start, three quarters of the fine-tune.
    mix = average_state_dicts([a, b], [0.25, 0.75])
    torch.testing.assert_close(mix["w"], torch.tensor([2.5, 5.0]))
    assert mix["n"].item() == 3
    torch.testing.assert_close(average_state_dicts([a, b], [1.0, 0.0])["w"], a["w"])
    for bad in ([0.5], [0.7, 0.7], [-0.5, 1.5], [float("nan"), 1.0]):
        with pytest.raises(ValueError, match="weights"):
            average_state_dicts([a, b], bad)


def test_average_checkpoints_script_writes_the_interpolation(model, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    start, tuned = tmp_path / "start.safetensors", tmp_path / "tuned.safetensors"
    save_checkpoint(start, model, {**PROVENANCE, "seed": "0"})
    moved = GfM(model.config)
    moved.load_state_dict({k: v + 1.0 if v.is_floating_point() else v for k, v in model.state_dict().items()})
    save_checkpoint(tuned, moved, {**PROVENANCE, "seed": "1", "real_clip": "kitti"})
    out = tmp_path / "mix.safetensors"
    script = Path(__file__).resolve().parents[2] / "scripts" / "average_checkpoints.py"
    subprocess.run([sys.executable, str(script), str(start), str(tuned), "--weights", "0.25", "0.75", "--out", str(out)],
                   check=True, capture_output=True)
    mixed = load_checkpoint(out)
    name = "normal_head.fc.bias"
    want = model.state_dict()[name] + 0.75
    torch.testing.assert_close(mixed.model.state_dict()[name], want, atol=2e-3, rtol=1e-3)  # stored fp16
    prov = mixed.meta.provenance
    assert prov["averaging_weights"] == "0.25,0.75" and prov["real_clip"] == "kitti"
    bad = subprocess.run([sys.executable, str(script), str(start), str(tuned), "--weights", "0.5", "--out", str(out)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "weights" in bad.stderr
