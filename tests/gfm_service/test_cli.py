"""The ``gfm`` command line end to end on a tiny synthetic clip (128x64, 4 frames).

synth -> predict -> eval -> adapt (2 steps) -> train (2 steps, then resumed), each checking
the files it wrote and that their values are finite; plus the one-line error contract.
Commands run in-process through ``main(argv)`` (one subprocess checks the real entry point).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gfm_service.cli import build_parser, main

W, H = 128, 64
FAST = ["--threads", "1", "-q"]


def _gfm(*argv: str) -> int:
    return main([*argv[:1], *FAST, *argv[1:]])


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory holding a 4-frame synthetic clip and a random tiny GfM checkpoint."""
    from models.checkpoint import save_checkpoint
    from models.config import GfMConfig
    from models.registry import build_model

    root = tmp_path_factory.mktemp("cli")
    assert _gfm("synth", "--domain", "kitti-like", "--frames", "4", "--seed", "3",
                "--width", str(W), "--height", str(H), "--out", str(root / "clip")) == 0
    import torch

    torch.manual_seed(0)
    save_checkpoint(root / "base.safetensors", build_model(GfMConfig(height=H, width=W)), {"note": "random init, test"})
    return root


@pytest.fixture(scope="module")
def wide_clip(work: Path) -> Path:
    """A 10-frame 256x128 clip of a textured road: long enough for a held-out split, and one
    that two-view pose estimation can follow (the 128x64 clip above is too small to track)."""
    assert _gfm("synth", "--domain", "high-wide-potholes", "--frames", "10", "--seed", "0",
                "--width", "256", "--height", "128", "--out", str(work / "wide")) == 0
    return work / "wide"


def test_synth_writes_a_readable_clip(work: Path) -> None:
    from adaptation.data.clips import read_clip

    clip = read_clip(work / "clip")
    assert len(clip) == 4 and clip.size == (W, H)
    assert clip.poses is not None and clip.domain == "kitti-like"
    assert len(list((work / "clip" / "frames").glob("*.png"))) == 4
    gt = clip.load_ground_truth(2)
    assert gt is not None and gt.gamma is not None and gt.normal is not None
    assert np.isfinite(gt.depth).all() and gt.valid.any()


def test_synth_list_domains_and_refuses_to_overwrite(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _gfm("synth", "--list-domains") == 0
    assert "kitti-like" in capsys.readouterr().out
    assert _gfm("synth", "--domain", "kitti-like", "--frames", "3", "--out", str(work / "clip")) == 2
    assert "already exists" in capsys.readouterr().err


def test_predict_writes_every_output(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = work / "pred"
    img = work / "clip" / "frames" / "000001.png"
    # Intrinsics given at the image size (here the model size); kitti-like at 128x64.
    assert _gfm("predict", str(img), "--fx", "74.4", "--fy", "74.4", "--cx", "62.8", "--cy", "29.3",
                "--camera-height", "1.65", "--checkpoint", str(work / "base.safetensors"), "--out", str(out)) == 0
    valid = np.load(out / "valid.npy")
    assert valid.shape == (H, W) and valid.dtype == bool and valid.any()
    for name in ("gamma", "depth", "height"):
        arr = np.load(out / f"{name}.npy")
        assert arr.shape == (H, W) and arr.dtype == np.float32 and np.isfinite(arr[valid]).all(), name
        png = cv2.imread(str(out / f"{name}.png"))
        assert png is not None and png.shape == (H + 16, W + 76, 3), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["model_size"] == summary["output_size"] == [W, H]
    assert np.allclose(summary["intrinsics"], [[74.4, 0, 62.8], [0, 74.4, 29.3], [0, 0, 1]])
    assert summary["gamma_path"] == "direct"
    assert np.linalg.norm(summary["normal"]) == pytest.approx(1.0, abs=1e-4)
    assert np.isfinite(summary["normal_angle_to_ref_deg"])
    # PLY: header names the vertex count, body holds 15 bytes (3 float32 + 3 uchar) per point.
    data = (out / "points.ply").read_bytes()
    header, body = data.split(b"end_header\n", 1)
    assert b"format binary_little_endian 1.0" in header
    assert f"element vertex {summary['points']}".encode() in header
    assert len(body) == 15 * summary["points"] and summary["points"] > 0
    pts = np.frombuffer(body, dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3)])["xyz"]
    assert np.isfinite(pts).all() and (pts[:, 2] > 0).all()


def test_eval_json_and_table(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["eval", "--checkpoint", str(work / "base.safetensors"), "--clips", str(work / "clip"),
            "--max-frames", "2", "--ransac-iterations", "200"]
    assert _gfm(*args, "--json", "--baseline") == 0
    reports = json.loads(capsys.readouterr().out)
    assert [r["gamma_path"] for r in reports] == ["direct", "ransac"]
    for r in reports:
        assert r["frames"] == 2 and r["gt_gamma"] == "exact"
        assert [b["max_depth"] for b in r["bins"]] == [20.0, 40.0, 60.0, 80.0]
        overall = r["bins"][-1]
        assert all(np.isfinite(overall["depth"][k]) for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1"))
        assert overall["depth"]["median_scale"] is None
        assert np.isfinite(overall["depth_median_scaled"]["median_scale"])
        assert np.isfinite(overall["gamma"]["abs_diff"]) and overall["gamma"]["count"] > 0
    assert _gfm(*args, "--out", str(work / "eval.txt")) == 0
    text = capsys.readouterr().out
    assert "depth (metric)" in text and "depth (median-scaled)" in text and "<=  20m" in text
    assert (work / "eval.txt").read_text().strip() == text.strip()


@pytest.mark.slow
def test_adapt_two_steps(work: Path, wide_clip: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from models.checkpoint import load_checkpoint

    out = work / "adapted.safetensors"
    assert _gfm("adapt", "--checkpoint", str(work / "base.safetensors"), "--clip", str(wide_clip),
                "--steps", "2", "--batch-size", "1", "--out", str(out), "--plot", str(work / "adapt.png")) == 0
    adapted, parent = load_checkpoint(out), load_checkpoint(work / "base.safetensors")
    assert adapted.meta.provenance["parent"] == str(work / "base.safetensors")
    assert adapted.meta.provenance["steps"] == "2" and adapted.meta.provenance["poses"] == "given"
    report = json.loads(out.with_suffix(".adapt.json").read_text())
    assert report["applied_steps"] == 2 and report["triplets"]["heldout_triplets"] >= 1
    assert {c["name"] for c in report["gate"]["checks"]} >= {"photometric", "normal", "plane_height", "canary_gamma"}
    assert "gate (held-out triplets" in capsys.readouterr().out
    a, p = adapted.model.state_dict(), parent.model.state_dict()
    assert all(np.isfinite(v.numpy()).all() for v in a.values())
    assert any(not np.array_equal(a[k].numpy(), p[k].numpy()) for k in a)
    assert cv2.imread(str(work / "adapt.png")) is not None
    # Never overwrite the parent.
    assert _gfm("adapt", "--checkpoint", str(work / "base.safetensors"), "--clip", str(work / "clip"),
                "--steps", "1", "--out", str(work / "base.safetensors")) == 2


@pytest.mark.slow
def test_train_two_steps_then_resume(work: Path) -> None:
    from models.checkpoint import load_checkpoint

    out = work / "trained.safetensors"
    common = ["--clips", str(work / "clip"), "--out", str(out), "--width", str(W), "--height", str(H),
              "--batch-size", "1", "--checkpoint-every", "1"]
    assert _gfm("train", *common, "--steps", "2", "--supervised") == 0
    first = load_checkpoint(out)
    assert first.config.width == W and first.config.height == H
    assert first.meta.provenance["steps"] == "2" and first.meta.provenance["mode"] == "supervised"
    assert _gfm("train", *common, "--steps", "3", "--supervised", "--resume") == 2  # flags would change it
    assert _gfm("train", "--clips", str(work / "clip"), "--out", str(out), "--batch-size", "1",
                "--checkpoint-every", "1", "--steps", "3", "--supervised", "--resume") == 0
    resumed = load_checkpoint(out)
    assert resumed.meta.provenance["steps"] == "3"
    assert all(np.isfinite(v.numpy()).all() for v in resumed.model.state_dict().values())
    # resuming without the size flags keeps the run's own architecture
    assert _gfm("train", "--clips", str(work / "clip"), "--out", str(out), "--batch-size", "1",
                "--steps", "4", "--supervised", "--resume") == 0
    again = load_checkpoint(out)
    assert (again.config.width, again.config.height) == (W, H) and again.meta.provenance["steps"] == "4"


@pytest.mark.slow
def test_train_self_supervised_with_learned_poses(work: Path, wide_clip: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from models.checkpoint import load_checkpoint

    out = work / "selfsup.safetensors"
    assert _gfm("train", "--clips", str(wide_clip), "--out", str(out), "--width", str(W), "--height", str(H),
                "--batch-size", "1", "--steps", "1", "--poses", "learned") == 0
    prov = load_checkpoint(out).meta.provenance
    assert (prov["mode"], prov["poses"]) == ("self-supervised", "learned")
    assert "photo" in capsys.readouterr().out  # the printed last loss terms


def test_user_errors_exit_2_with_one_line(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = str(work / "base.safetensors")
    cases = [
        ["predict", str(work / "missing.png"), "--fx", "1", "--fy", "1", "--cx", "0", "--cy", "0",
         "--camera-height", "1", "--checkpoint", base, "--out", str(work / "x")],
        ["predict", str(work / "clip" / "frames" / "000000.png"), "--fx", "70", "--fy", "70", "--cx", "1e6",
         "--cy", "30", "--camera-height", "1.65", "--checkpoint", base, "--out", str(work / "x")],
        ["eval", "--checkpoint", str(work / "nope.safetensors"), "--clips", str(work / "clip")],
        ["eval", "--checkpoint", base, "--clips", str(work / "no-such-clip")],
        ["adapt", "--checkpoint", base, "--clip", str(work / "pred"), "--steps", "1", "--out", str(work / "y.safetensors")],
    ]
    for argv in cases:
        assert _gfm(*argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"gfm {argv[0]}: error: ") and "\n" not in err and "Traceback" not in err, err
    # Malformed options are argparse errors: exit 2 as well.
    with pytest.raises(SystemExit) as exc:
        _gfm("predict", "x.png", "--fx", "-3", "--fy", "1", "--cx", "0", "--cy", "0", "--camera-height", "1", "--out", "o")
    assert exc.value.code == 2
    assert "--fx: expected a number > 0" in capsys.readouterr().err


@pytest.mark.slow
def test_entry_point_error_has_no_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gfm_service.cli", "eval", "--checkpoint", str(tmp_path / "none.safetensors"),
         "--clips", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr


def test_every_option_is_explained() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == {"synth", "predict", "train", "adapt", "eval", "serve"}
    for name, p in sub.choices.items():
        assert p.description, name
        for action in p._actions:
            assert action.help, f"gfm {name} {action.option_strings or action.dest} has no help"
        p.format_help()  # renders without error


def test_serve_passes_settings_to_run_server(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list = []
    monkeypatch.setattr("gfm_service.server.run_server", seen.append)  # no real server
    assert _gfm("serve", "--host", "127.0.0.1", "--port", "8123", "--data-dir", str(tmp_path)) == 0
    (settings,) = seen
    assert (settings.host, settings.port, settings.data_dir) == ("127.0.0.1", 8123, tmp_path)
    assert _gfm("serve", "--port", "70000") == 2  # rejected by Settings: one line, exit 2


def test_serve_flags_parse_to_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from gfm_service.server import settings_from_args

    for var in ("GFM_PORT", "GFM_MODEL_WIDTH", "GFM_LOG_JSON", "GFM_INFER_TOKENS", "GFM_GATE_MARGIN"):
        monkeypatch.delenv(var, raising=False)
    args = build_parser().parse_args([
        "serve", "--data-dir", str(tmp_path), "--port", "8124", "--model-width", "320", "--model-height", "96",
        "--max-queue-length", "3", "--gate-margin", "0.05", "--infer-token", "infer-token-1",
        "--infer-token", "infer-token-2", "--admin-token", "admin-token-1", "--plain-logs", "--log-level", "DEBUG",
    ])
    s = settings_from_args(args)
    assert (s.data_dir, s.port, s.model_width, s.model_height) == (tmp_path, 8124, 320, 96)
    assert (s.max_queue_length, s.gate_margin, s.log_level, s.log_json) == (3, 0.05, "DEBUG", False)
    assert s.infer_tokens == ["infer-token-1", "infer-token-2"] and s.admin_tokens == ["admin-token-1"]
    # flags not given keep the Settings defaults
    assert settings_from_args(build_parser().parse_args(["serve"])).port == 8000


def test_serve_rejects_a_model_size_not_a_multiple_of_32(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("gfm_service.server.run_server", lambda settings: pytest.fail("server started"))
    assert _gfm("serve", "--model-width", "100") == 2
    err = capsys.readouterr().err
    assert "multiples of 32" in err and err.strip().count("\n") == 0
