"""The ``gfm`` command line end to end on a tiny synthetic clip (128x64, 4 frames).

synth -> predict -> eval -> adapt (2 steps) -> train (2 steps, then resumed), each checking
the files it wrote and that their values are finite; plus the one-line error contract.
Commands run in-process through ``main(argv)`` (one subprocess checks the real entry point).

Plain image folders and videos (640x192 frames of a synthetic clip, copied out of it or
written as MJPG) with ``--fx --fy --cx --cy --camera-height``: predicted and adapted on,
and refused, with exit 2 and the API's own message, where ``POST /v1/infer`` answers 422.
``gfm serve``: its log lines are JSON and one names the URL (slow: a real server).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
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

    from models.adapters import is_adapter, load_adapter, load_network
    from models.checkpoint import load_checkpoint

    out = work / "adapted.safetensors"
    logo = [[[0.9, 0.0], [1.0, 0.0], [1.0, 0.1], [0.9, 0.1]]]
    (work / "mask.json").write_text(json.dumps(logo))
    assert _gfm("adapt", "--checkpoint", str(work / "base.safetensors"), "--clip", str(wide_clip),
                "--steps", "2", "--batch-size", "1", "--step-weight", "0.5", "--keep", "1", "--out", str(out),
                "--plot", str(work / "adapt.png"), "--static-mask", str(work / "mask.json")) == 0
    assert is_adapter(out)  # the default adapt mode: an adapter file on its parent
    provenance = load_adapter(out).provenance
    adapted, parent = load_network(out, base=work / "base.safetensors"), load_checkpoint(work / "base.safetensors")
    assert provenance["parent"] == str(work / "base.safetensors")
    assert provenance["steps"] == "2" and provenance["poses"] == "given" and provenance["step_weight"] == "0.5"
    assert provenance["keep_weight"] == "1.0"
    assert json.loads(provenance["static_mask"]) == logo
    report = json.loads(out.with_suffix(".adapt.json").read_text())
    assert report["applied_steps"] == 2 and report["triplets"]["heldout_triplets"] >= 1
    assert all(0 < h["keep_fraction"] < 1 for h in report["history"])  # --keep 1: L_keep held part of each frame
    assert {c["name"] for c in report["gate"]["checks"]} >= {"photometric", "normal", "plane_height", "canary_gamma"}
    assert "gate (held-out triplets" in capsys.readouterr().out
    a, p = adapted.state_dict(), parent.model.state_dict()
    assert all(np.isfinite(v.numpy()).all() for v in a.values())
    assert any(not np.array_equal(a[k].numpy(), p[k].numpy()) for k in a)
    assert cv2.imread(str(work / "adapt.png")) is not None
    # Never overwrite the parent.
    assert _gfm("adapt", "--checkpoint", str(work / "base.safetensors"), "--clip", str(work / "clip"),
                "--steps", "1", "--out", str(work / "base.safetensors")) == 2


def test_predict_leaves_the_static_mask_without_depth(work: Path) -> None:
    img, mask = work / "clip" / "frames" / "000001.png", work / "bonnet.json"
    mask.write_text("[[[0, 0.75], [1, 0.75], [1, 1], [0, 1]]]")
    camera = ("--fx", "74.4", "--fy", "74.4", "--cx", "62.8", "--cy", "29.3", "--camera-height", "1.65",
              "--checkpoint", str(work / "base.safetensors"))
    assert _gfm("predict", str(img), *camera, "--out", str(work / "plain")) == 0
    assert _gfm("predict", str(img), *camera, "--static-mask", str(mask), "--out", str(work / "masked")) == 0
    plain, masked = np.load(work / "plain" / "valid.npy"), np.load(work / "masked" / "valid.npy")
    bonnet = np.zeros_like(plain)
    bonnet[(np.arange(H) + 0.5) / H >= 0.75] = True
    assert plain[bonnet].any() and not masked[bonnet].any()
    np.testing.assert_array_equal(masked[~bonnet], plain[~bonnet])
    assert np.isnan(np.load(work / "masked" / "depth.npy")[bonnet]).all()
    summaries = [json.loads((work / d / "summary.json").read_text()) for d in ("plain", "masked")]
    assert summaries[1]["static_mask"] == [[[0, 0.75], [1, 0.75], [1, 1], [0, 1]]] and "static_mask" not in summaries[0]
    assert summaries[1]["points"] < summaries[0]["points"]  # no point on the bonnet


@pytest.mark.parametrize(("content", "names"), [
    ("[[[0, 0.8], [1, 0.8], [1, 1.5]]]", "static_mask[0][2]"),
    ("[[[0, 0.8], [1, 0.8]", "is not JSON"),
    (None, "cannot read"),
])
def test_a_bad_static_mask_is_a_usage_error(work: Path, content: str | None, names: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    path = work / ("no-such-mask.json" if content is None else "bad-mask.json")
    if content is not None:
        path.write_text(content)
    with pytest.raises(SystemExit) as exc:
        _gfm("adapt", "--clip", str(work / "clip"), "--steps", "1", "--out", str(work / "x.safetensors"),
             "--static-mask", str(path))
    assert exc.value.code == 2 and names in capsys.readouterr().err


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
    with pytest.raises(SystemExit) as exc:
        _gfm("adapt", "--clip", "c", "--out", "o", "--step-weight", "0")
    assert exc.value.code == 2 and "--step-weight: expected a number in (0, 1]" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        _gfm("adapt", "--clip", "c", "--out", "o", "--keep", "-1")
    assert exc.value.code == 2 and "--keep: expected a number >= 0" in capsys.readouterr().err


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


def test_serve_passes_settings_to_run_server(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from gfm_service.server import TOKENS_IN_PS

    seen: list = []
    monkeypatch.setattr("gfm_service.server.run_server", lambda s, notes=(): seen.append((s, list(notes))))  # no server
    assert _gfm("serve", "--host", "127.0.0.1", "--port", "8123", "--data-dir", str(tmp_path)) == 0
    ((settings, notes),) = seen
    assert (settings.host, settings.port, settings.data_dir) == ("127.0.0.1", 8123, tmp_path) and notes == []
    # a token on the command line: the warning waits for run_server's (JSON) logging, nothing is printed before
    assert _gfm("serve", "--data-dir", str(tmp_path), "--admin-token", "a" * 32) == 0
    assert seen[-1][1] == [TOKENS_IN_PS] and capsys.readouterr().err == ""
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


# ----------------------------------------------------------------------------- image folders and videos
FW, FH = 640, 192  # the frames' size; the model runs at 128x64


@pytest.fixture(scope="module")
def frames(work: Path) -> dict[str, Path]:
    """A 4-frame 640x192 gfm clip, its frames as a plain image folder and as an MJPG video."""
    clip = work / "clip640"
    assert _gfm("synth", "--domain", "kitti-like", "--frames", "4", "--seed", "1", "--width", str(FW),
                "--height", str(FH), "--out", str(clip)) == 0
    folder = work / "imgs640"
    folder.mkdir()
    for f in sorted((clip / "frames").glob("*.png")):
        shutil.copy(f, folder / f.name)
    video = work / "clip640.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (FW, FH))
    for f in sorted(folder.glob("*.png")):
        writer.write(cv2.imread(str(f)))
    writer.release()
    return {"clip": clip, "folder": folder, "video": video}


def _camera_flags(clip: Path) -> list[str]:
    """--fx --fy --cx --cy --camera-height of a gfm clip's own clip.json."""
    meta = json.loads((clip / "clip.json").read_text())
    K = meta["K"]
    return ["--fx", repr(K[0][0]), "--fy", repr(K[1][1]), "--cx", repr(K[0][2]), "--cy", repr(K[1][2]),
            "--camera-height", repr(meta["camera_height"])]


def test_predict_on_an_image_folder_and_a_video(work: Path, frames: dict[str, Path]) -> None:
    from models.camera import mounting_normal, scale_intrinsics

    base = ["--checkpoint", str(work / "base.safetensors")]
    cam = _camera_flags(frames["clip"])
    out = work / "pred-folder"
    assert _gfm("predict", str(frames["folder"]), *cam, "--intrinsics-size", f"{FW}x{FH}", "--pitch", "3",
                *base, "--out", str(out)) == 0
    index = json.loads((out / "index.json").read_text())
    assert [f["dir"] for f in index["frames"]] == ["000000", "000001", "000002", "000003"]
    assert index["frames"][1]["image"] == str(frames["folder"] / "000001.png")
    summary = json.loads((out / "000001" / "summary.json").read_text())
    assert summary["image_size"] == [FW, FH] and summary["output_size"] == [W, H]
    K = np.array(json.loads((frames["clip"] / "clip.json").read_text())["K"])
    assert np.allclose(summary["intrinsics"], scale_intrinsics(K, (FW, FH), (W, H)))
    assert np.allclose(summary["normal_ref"], mounting_normal(3.0, 0.0))
    gamma = np.load(out / "000001" / "gamma.npy")
    assert gamma.shape == (H, W) and np.isfinite(gamma).all()
    # one pipeline: the folder's frame 1 == that image alone == the gfm clip's frame 1 with its own camera
    single = work / "pred-single"
    assert _gfm("predict", str(frames["folder"] / "000001.png"), *cam, "--pitch", "3", *base, "--out", str(single)) == 0
    assert np.array_equal(np.load(single / "gamma.npy"), gamma)
    from_clip = work / "pred-clip"
    assert _gfm("predict", str(frames["clip"]), *base, "--out", str(from_clip)) == 0
    assert np.array_equal(np.load(from_clip / "000001" / "gamma.npy"), gamma)

    video_out = work / "pred-video"
    assert _gfm("predict", str(frames["video"]), *cam, *base, "--out", str(video_out)) == 0
    index = json.loads((video_out / "index.json").read_text())
    assert len(index["frames"]) == 4 and index["frames"][2]["image"] == f"{frames['video']}#000002"
    for f in index["frames"]:
        valid = np.load(video_out / f["dir"] / "valid.npy")
        depth = np.load(video_out / f["dir"] / "depth.npy")
        assert valid.shape == (H, W) and valid.any() and np.isfinite(depth[valid]).all()


def _refusals() -> list:
    """(name, inline fields as POST /v1/infer takes them, the gfm flags saying the same, code)."""
    K = {"fx": 372.0, "fy": 369.4, "cx": 313.9, "cy": 88.3}
    small = {"fx": 74.4, "fy": 74.4, "cx": 62.8, "cy": 29.3}  # kitti-like at 128x64
    return [
        ("128x64 intrinsics on a 640x192 frame", {**small, "width": 128, "height": 64, "camera_height": 1.65},
         "intrinsics_size_mismatch"),
        ("cx 1.5 widths right of the image", {**K, "cx": 2.5 * FW, "width": FW, "height": FH, "camera_height": 1.65},
         "invalid_intrinsics"),
        ("cy above the image", {**K, "cy": -1.5 * FH, "width": FW, "height": FH, "camera_height": 1.65},
         "invalid_intrinsics"),
        ("camera height 0.01 m", {**K, "width": FW, "height": FH, "camera_height": 0.01}, "invalid_camera_height"),
    ]


def _flags(fields: dict) -> list[str]:
    return ["--fx", repr(fields["fx"]), "--fy", repr(fields["fy"]), "--cx", repr(fields["cx"]), "--cy",
            repr(fields["cy"]), "--intrinsics-size", f"{fields['width']}x{fields['height']}",
            "--camera-height", repr(fields["camera_height"])]


@pytest.mark.parametrize("case", _refusals(), ids=lambda c: c[0])
def test_the_cli_refuses_what_the_api_refuses_in_its_words(
    case: tuple, work: Path, frames: dict[str, Path], app_client: object, capsys: pytest.CaptureFixture[str]
) -> None:
    _, fields, code = case
    image = frames["folder"] / "000000.png"
    r = app_client.post("/v1/infer", files={"image": ("f.png", image.read_bytes())},  # type: ignore[attr-defined]
                        data={k: str(v) for k, v in fields.items()})
    assert r.status_code == 422 and r.json()["error"]["code"] == code, r.text
    message = r.json()["error"]["message"]
    base = ["--checkpoint", str(work / "base.safetensors")]
    runs = [
        ("predict", [str(image), *_flags(fields), *base, "--out", str(work / "refused")]),
        ("predict", [str(frames["folder"]), *_flags(fields), *base, "--out", str(work / "refused")]),
        ("predict", [str(frames["video"]), *_flags(fields), *base, "--out", str(work / "refused")]),
        ("adapt", ["--clip", str(frames["folder"]), *_flags(fields), *base, "--steps", "1",
                   "--out", str(work / "refused.safetensors")]),
    ]
    for command, argv in runs:
        assert _gfm(command, *argv) == 2, argv
        assert capsys.readouterr().err == f"gfm {command}: error: {message}\n", argv
    assert not (work / "refused").exists() and not (work / "refused.safetensors").exists()


def test_camera_options_are_needed_together(work: Path, frames: dict[str, Path],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    base = ["--checkpoint", str(work / "base.safetensors"), "--out", str(work / "refused")]
    cam = _camera_flags(frames["clip"])
    cases = [
        (["predict", str(frames["folder"]), *base], "a plain image folder carries no calibration"),
        (["predict", str(frames["video"]), *cam[:-2], *base], "(missing --camera-height)"),
        (["adapt", "--clip", str(frames["folder"]), "--steps", "1", *base], "(missing --fx, --fy, --cx, --cy, "
                                                                            "--camera-height)"),
        (["predict", str(frames["folder"]), *cam[2:], *base], "give all of --fx --fy --cx --cy (missing --fx)"),
        (["predict", str(frames["folder"]), "--intrinsics-size", "640x192", "--camera-height", "1.6", *base],
         "--intrinsics-size states the size of --fx --fy --cx --cy"),
        (["predict", str(frames["folder"] / "000000.png"), "--camera-height", "1.6", *base],
         "an image carries no calibration"),
        (["predict", str(frames["folder"]), *cam, "--pitch", "50", *base],
         "mounting: pitch_deg: Input should be less than or equal to 45"),
    ]
    for argv, words in cases:
        assert _gfm(*argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith(f"gfm {argv[0]}: error: ") and words in err and err.count("\n") == 1, (argv, err)
    with pytest.raises(SystemExit) as exc:
        _gfm("predict", str(frames["folder"]), *cam, "--intrinsics-size", "640", *base)
    assert exc.value.code == 2 and "expected WIDTHxHEIGHT" in capsys.readouterr().err


def test_a_hand_written_clip_json_is_told_what_it_needs(work: Path, frames: dict[str, Path],
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    clip = work / "handwritten"
    shutil.copytree(frames["folder"], clip / "frames")
    meta = json.loads((frames["clip"] / "clip.json").read_text())
    (clip / "clip.json").write_text(json.dumps({"K": meta["K"], "camera_height": 1.65}))
    argv = ["predict", str(clip), "--checkpoint", str(work / "base.safetensors"), "--out", str(work / "hw")]
    assert _gfm(*argv) == 2
    err = capsys.readouterr().err
    assert 'clip.json: has no "format", expected \'gfm-clip/1\'' in err
    for key in ('"format": "gfm-clip/1"', '"width"', '"height"', '"n_frames"', '"K"', '"camera_height"'):
        assert key in err, key
    # what the message asks for is enough
    (clip / "clip.json").write_text(json.dumps({"format": "gfm-clip/1", "width": FW, "height": FH, "n_frames": 4,
                                                "K": meta["K"], "camera_height": 1.65}))
    assert _gfm(*argv) == 0
    assert len(json.loads((work / "hw" / "index.json").read_text())["frames"]) == 4


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["folder", "video"])
def test_adapt_on_an_image_folder_or_video(work: Path, wide_clip: Path, kind: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from models.adapters import load_adapter

    src = work / f"wide-{kind}"
    if kind == "folder":
        shutil.copytree(wide_clip / "frames", src)
    else:
        src = src.with_suffix(".avi")
        writer = cv2.VideoWriter(str(src), cv2.VideoWriter_fourcc(*"MJPG"), 10, (256, 128))
        writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
        for f in sorted((wide_clip / "frames").glob("*.png")):
            writer.write(cv2.imread(str(f)))
        writer.release()
    out = work / f"adapted-{kind}.safetensors"
    assert _gfm("adapt", "--checkpoint", str(work / "base.safetensors"), "--clip", str(src), *_camera_flags(wide_clip),
                "--pitch", "6", "--steps", "2", "--batch-size", "1", "--out", str(out)) == 0
    prov = load_adapter(out).provenance
    assert prov["poses"] == "estimated" and prov["clip"] == str(src) and prov["camera_pitch"] == "6.0"
    assert float(prov["camera_fx"]) == json.loads((wide_clip / "clip.json").read_text())["K"][0][0]
    report = json.loads(out.with_suffix(".adapt.json").read_text())
    assert report["applied_steps"] == 2 and report["triplets"]["heldout_triplets"] >= 1
    assert "gate (held-out triplets" in capsys.readouterr().out


# ----------------------------------------------------------------------------- serve: JSON lines
def test_configure_logging_makes_every_stderr_line_json() -> None:
    """Python warnings, torch's own log handlers, uvicorn's and other libraries' loggers: JSON."""
    code = """
import logging, warnings
import torch  # installs torch._logging's stream handlers (plain 'W1217 ...' lines)
from gfm_service.logs import configure_logging
configure_logging("INFO", True)
warnings.warn("a python warning")
logging.getLogger("torch.onnx._internal.exporter._registration").warning("torchvision is not installed. Skipping x")
logging.getLogger("uvicorn.error").info("Uvicorn running on %s", "http://h:1", extra={"color_message": "ansi"})
logging.getLogger("somelib").warning("a library warning")
logging.getLogger("gfm_service.x").info("ours", extra={"k": 1})
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    docs = [json.loads(line) for line in proc.stderr.splitlines()]  # every line, or JSONDecodeError
    assert [d["logger"] for d in docs] == ["py.warnings", "torch.onnx._internal.exporter._registration",
                                           "uvicorn.error", "somelib", "gfm_service.x"]
    assert docs[0]["msg"].endswith("UserWarning: a python warning") and docs[0]["level"] == "WARNING"
    assert docs[2]["msg"] == "Uvicorn running on http://h:1" and "color_message" not in docs[2]
    assert docs[4]["k"] == 1


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_serve_logs_json_lines_and_names_its_url(tmp_path: Path) -> None:
    """A real ``gfm serve`` (ONNX Runtime: its export logs torch warnings) with a token on the
    command line: every line on stdout and stderr is JSON, one names the URL; SIGINT stops it."""
    import httpx

    port = _free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GFM_MODEL_WIDTH": "128", "GFM_MODEL_HEIGHT": "64",
           "GFM_API_TORCH_THREADS": "1", "GFM_RUNTIME": "onnx", "GFM_LOG_LEVEL": "INFO"}
    env.pop("GFM_LOG_JSON", None)
    err_path, out_path = tmp_path / "stderr.log", tmp_path / "stdout.log"
    with open(err_path, "wb") as err, open(out_path, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "gfm_service.cli", "serve", "--data-dir", str(tmp_path / "d"),
                                 "--host", "127.0.0.1", "--port", str(port), "--admin-token", "t" * 32],
                                stdout=out, stderr=err, env=env)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and "listening on" not in err_path.read_text():
            assert proc.poll() is None, err_path.read_text()[-3000:]
            time.sleep(0.2)
        assert httpx.get(url + "/readyz", timeout=30).status_code == 200
        # the background ONNX export of the base: torch's exporter logs through its own handlers
        while time.monotonic() < deadline and '"logger": "torch.' not in err_path.read_text():
            time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=30)
    lines = err_path.read_text().splitlines() + out_path.read_text().splitlines()
    docs = []
    for line in lines:
        try:
            docs.append(json.loads(line))
        except json.JSONDecodeError:
            pytest.fail(f"not a JSON line: {line!r}")
    listening = [d for d in docs if d.get("url")]
    assert [(d["logger"], d["msg"], d["url"], d["port"]) for d in listening] == [
        ("gfm_service.server.listening", f"listening on {url}", url, port)]
    loggers = {d["logger"] for d in docs}
    assert {"gfm_service.server", "gfm_service.app", "uvicorn.error"} <= loggers, loggers
    assert any(name.startswith("torch.") for name in loggers), loggers  # the exporter's warnings, as JSON
    assert any("visible in ps" in d["msg"] for d in docs if d["logger"] == "gfm_service.server")
    assert proc.returncode == 0, lines[-5:]
