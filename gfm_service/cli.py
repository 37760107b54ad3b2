"""The ``gfm`` command line: synth, predict, train, adapt, eval, serve.

Each subcommand is a small function over the library (``adaptation``, ``models``) and the
service (``gfm_service.server``, imported only by ``gfm serve``). User errors (missing files,
bad intrinsics, unreadable clips or checkpoints) print one line ``gfm <command>: error: ...``
on stderr and exit with status 2; argparse does the same for malformed options. Set
``GFM_DEBUG=1`` to get the full traceback instead.

Intrinsics and camera heights given on the command line (``--fx --fy --cx --cy
--camera-height``, stated for ``--intrinsics-size`` or the image's own size) pass the API's
one check (:func:`gfm_service.schemas.cameras.inline_camera`, ``check_image_size``,
``check_mounting``): what ``POST /v1/infer`` answers with a 422, ``gfm`` refuses with the
same message and exit status 2.

Example:
    >>> build_parser().parse_args(["synth", "--domain", "kitti-like", "--frames", "3", "--out", "x"]).frames
    3
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import traceback
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from adaptation.losses import LossConfig
from adaptation.training import BASE_TRAINING_LR, TrainConfig
from adaptation.triplets import PoseMode, SourceConfig
from models.config import input_size
from models.registry import DEFAULT_VARIANT

__all__ = ["build_parser", "main"]

EXIT_USAGE = 2
"""Exit status of every user error (the argparse convention)."""


class CliError(Exception):
    """A user error reported as one line and exit status 2."""


# ----------------------------------------------------------------------------- option types
def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from err
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _unit_interval(text: str) -> float:
    value = _finite(text)
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return value


def _non_negative(text: str) -> float:
    value = _finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from err
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def _size(text: str) -> int:
    value = _count(text)
    if value % 32:
        raise argparse.ArgumentTypeError(f"model input sizes must be multiples of 32, got {value}")
    return value


def _wxh(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if m is None or min(int(m[1]), int(m[2])) < 1:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (e.g. 640x192), got {text!r}")
    return int(m[1]), int(m[2])


def _static_mask(path: str) -> Any:
    """A camera's :class:`~models.static_mask.StaticMask` from a JSON file: ``[[[x, y], ...], ...]``,
    the API's ``static_mask``."""
    from models.checks import GeometryInputError
    from models.static_mask import StaticMask

    try:
        return StaticMask.from_lists(json.loads(Path(path).read_text(encoding="utf-8")))
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot read {path!r}: {err.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise argparse.ArgumentTypeError(f"{path!r} is not JSON: {err}") from None
    except GeometryInputError as err:
        raise argparse.ArgumentTypeError(f"{path!r}: {err}") from None


def _static_mask_option(p: argparse.ArgumentParser, effect: str) -> None:
    """``--static-mask JSON``, read by :func:`_static_mask`; ``effect`` says what it does to the command."""
    p.add_argument("--static-mask", type=_static_mask, default=None, metavar="JSON",
                   help="a JSON file of polygons where the camera sees no scene (its bonnet, a logo), [[[x, y], ...], "
                        f"...] in fractions of the image, (0, 0) top left, as the API's static_mask: {effect}")


# ----------------------------------------------------------------------------- shared helpers
def _progress(total: int, desc: str, quiet: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="it", disable=quiet, dynamic_ncols=True, leave=False)


def _read_clips(paths: Sequence[str]) -> list[Any]:
    from adaptation.data.clips import read_clip

    return [read_clip(p) for p in paths]


_INTRINSICS = ("fx", "fy", "cx", "cy")


def _given_intrinsics(args: argparse.Namespace) -> tuple[float, float, float, float] | None:
    """(fx, fy, cx, cy) from the options: all four or none; --intrinsics-size needs them."""
    given = [getattr(args, n) for n in _INTRINSICS]
    if all(v is None for v in given):
        if args.intrinsics_size is not None:
            raise CliError("--intrinsics-size states the size of --fx --fy --cx --cy; give those four too")
        return None
    missing = [f"--{n}" for n, v in zip(_INTRINSICS, given) if v is None]
    if missing:
        raise CliError(f"give all of --fx --fy --cx --cy (missing {', '.join(missing)})")
    fx, fy, cx, cy = given
    return fx, fy, cx, cy


def _checked_camera(K: np.ndarray, image_size: tuple[int, int], camera_height: float,
                    stated_size: tuple[int, int] | None) -> Any:
    """The camera of ``K`` stated for ``stated_size`` (default: the image's), checked by the
    API's rules (:func:`gfm_service.schemas.cameras.inline_camera`, ``check_image_size``).

    Raises:
        CameraInputError: the API's message (``invalid_intrinsics``, ``invalid_camera_height``,
            ``intrinsics_size_mismatch``); a ValueError, so one line and exit 2.
    """
    from gfm_service.schemas.cameras import check_image_size, inline_camera

    width, height = stated_size or image_size
    intr, h_c = inline_camera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height,
                              camera_height)
    check_image_size(intr, *image_size)
    return intr.camera(h_c)


def _checked_mounting(args: argparse.Namespace) -> None:
    from gfm_service.schemas.cameras import check_mounting

    if args.pitch is not None or args.roll is not None:
        check_mounting(args.pitch, args.roll)


def _open_clip(args: argparse.Namespace, path: str) -> Any:
    """A clip of any layout (gfm, KITTI, image folder, video) with the camera options applied.

    An image folder or a video carries no calibration: --fx --fy --cx --cy --camera-height
    are required. On a gfm or KITTI clip they (and --pitch/--roll) override the stored values.
    Whatever the caller gave is checked with the API's rules against the frames' size.
    """
    from adaptation.data.clips import clip_layout, read_clip

    layout = clip_layout(path)
    intrinsics = _given_intrinsics(args)
    if layout in ("folder", "video"):
        missing = [f"--{n}" for n in _INTRINSICS if getattr(args, n) is None]
        missing += ["--camera-height"] if args.camera_height is None else []
        if missing:
            what = "a plain image folder" if layout == "folder" else "a video"
            raise CliError(f"{path}: {what} carries no calibration: give --fx --fy --cx --cy (pixels of its frames, "
                           f"or of --intrinsics-size WxH) and --camera-height METRES (missing {', '.join(missing)})")
    _checked_mounting(args)
    clip = read_clip(path, intrinsics=intrinsics, camera_height=args.camera_height)
    if intrinsics is not None or args.camera_height is not None:
        _checked_camera(clip.K, clip.size, clip.camera_height, args.intrinsics_size)
    if args.pitch is not None or args.roll is not None:
        clip = replace(clip, normal_ref=None,
                       pitch_deg=args.pitch if args.pitch is not None else (clip.pitch_deg or 0.0),
                       roll_deg=args.roll if args.roll is not None else (clip.roll_deg or 0.0))
    return clip


def _checkpoint_path(checkpoint: str | None) -> Path:
    """``checkpoint``, or the shipped base weights when None; it must exist."""
    from models.registry import default_weights_path

    if checkpoint is None:
        path = default_weights_path()
        if not path.is_file():
            raise CliError(f"no --checkpoint given and no shipped base weights at {path}")
        return path
    path = Path(checkpoint)
    if not path.is_file():
        raise CliError(f"checkpoint {path} does not exist")
    return path


def _base_path(base: str | None) -> Path | None:
    """``--base`` (it must exist), else the shipped base weights if they are there."""
    from models.registry import default_weights_path

    if base is not None:
        return _checkpoint_path(base)
    shipped = default_weights_path()
    return shipped if shipped.is_file() else None


def _network(checkpoint: str | None, base: str | None) -> tuple[Any, str]:
    """The network of ``checkpoint`` (default: the shipped base weights): a whole checkpoint,
    or an adapter merged onto ``--base`` (default: the shipped base weights, which must be
    the base it was made on); and its label."""
    from models.adapters import load_network

    path = _checkpoint_path(checkpoint)
    return load_network(path, _base_path(base)), str(path)


def _load_model(checkpoint: str | None, base: str | None = None) -> tuple[Any, str]:
    """:func:`_network` in its serving form (:func:`models.predict.for_inference`)."""
    from models.predict import for_inference

    model, label = _network(checkpoint, base)
    return for_inference(model), label


def _json_dump(path: Path, data: object) -> None:
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


# ----------------------------------------------------------------------------- synth
def cmd_synth(args: argparse.Namespace) -> int:
    from adaptation.synthetic import DOMAINS
    from adaptation.synthetic.domains import write_domain_clip

    if args.list_domains:
        for name, dom in DOMAINS.items():
            print(f"{name:24s} {dom.description}")
        return 0
    missing = [f"--{n}" for n in ("domain", "frames", "out") if getattr(args, n) is None]
    if missing:
        raise CliError(f"missing {', '.join(missing)} (or use --list-domains)")
    if args.frames < 3:
        raise CliError(f"--frames: a clip needs at least 3 frames, got {args.frames}")
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise CliError(f"{out} already exists (pass --overwrite to replace it)")
    bar = _progress(args.frames, f"synth {args.domain}", args.quiet)

    def tick(done: int, _total: int) -> None:
        bar.update(done - bar.n)

    try:
        write_domain_clip(out, args.domain, args.frames, args.seed, width=args.width, height=args.height,
                          overwrite=args.overwrite, progress=tick)
    finally:
        bar.close()
    print(f"wrote {args.frames} frames of {args.domain} ({args.width}x{args.height}, seed {args.seed}) to {out}")
    return 0


# ----------------------------------------------------------------------------- predict
def _runtime(args: argparse.Namespace, model: Any, checkpoint: Path, size: tuple[int, int]) -> Any:
    """The ONNX runtime ``--runtime`` asks for, with the service's rule and export files
    (``<onnx-dir>/<sha256 of the checkpoint>-<W>x<H>.onnx``, exported once); None: torch."""
    from gfm_service.services.runtimes import OnnxExports, export_encoders, use_onnx
    from gfm_service.store import sha256_hex
    from models.gfm import GfM

    if not (isinstance(model, GfM) and use_onnx(args.runtime)):
        return None
    exports = OnnxExports(Path(args.onnx_dir), threads=args.threads, encoders=export_encoders(args.runtime))
    if not exports.wants(model.config):
        return None
    return exports.export_now(model, sha256_hex(checkpoint.read_bytes()), size)


def _predict_inputs(args: argparse.Namespace) -> tuple[list[tuple[str, Any]], Any, np.ndarray, int]:
    """What ``gfm predict`` runs on: ``[(label, load() -> rgb)]``, the checked camera, the
    reference normal and the frame count. One image, or every frame of a clip (folder, video,
    gfm or KITTI clip)."""
    from adaptation.data.clips import VIDEO_EXTENSIONS, read_rgb
    from adaptation.triplets import reference_normal
    from models.camera import PinholeCamera, mounting_normal

    src = Path(args.image)
    if not src.exists():
        raise CliError(f"image {src} does not exist")
    if src.is_file() and src.suffix.lower() not in VIDEO_EXTENSIONS:
        intrinsics = _given_intrinsics(args)
        missing = [f"--{n}" for n in _INTRINSICS if getattr(args, n) is None]
        missing += ["--camera-height"] if args.camera_height is None else []
        if missing:
            raise CliError(f"an image carries no calibration: give --fx --fy --cx --cy (pixels of IMAGE, or of "
                           f"--intrinsics-size WxH) and --camera-height METRES (missing {', '.join(missing)})")
        _checked_mounting(args)
        assert intrinsics is not None
        rgb = read_rgb(src)
        fx, fy, cx, cy = intrinsics
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        camera = _checked_camera(K, (rgb.shape[1], rgb.shape[0]), args.camera_height, args.intrinsics_size)
        return [(str(src), lambda: rgb)], camera, mounting_normal(args.pitch or 0.0, args.roll or 0.0), 1
    clip = _open_clip(args, str(src))
    camera = PinholeCamera.from_matrix(clip.K, clip.width, clip.height, clip.camera_height)
    frames = [(str(clip.frame_paths[i]), lambda i=i: clip.load_image(i)) for i in range(len(clip))]
    return frames, camera, reference_normal(clip), len(clip)


def cmd_predict(args: argparse.Namespace) -> int:
    from models.prediction_files import save_prediction
    from models.predict import predict

    frames, camera, n_ref, n = _predict_inputs(args)
    model, label = _load_model(args.checkpoint, args.base)
    size = input_size(model.config, args.width, args.height)
    runner = _runtime(args, model, Path(label), size)
    out = Path(args.out)
    model_info = {"checkpoint": label, "architecture": type(model).__name__, "config": model.config.to_dict(),
                  "runtime": "torch" if runner is None else runner.name}
    index = []
    bar = _progress(n, "predict", args.quiet or n == 1)
    for i, (name, load) in enumerate(frames):
        rgb = load()
        pred = predict(model if runner is None else runner, rgb, camera, input_size=size, up=n_ref,
                       static_mask=args.static_mask)
        frame_out = out if n == 1 else out / f"{i:06d}"
        summary = save_prediction(frame_out, rgb, pred, max_depth=args.max_depth, normal_ref=n_ref, extra={
            "image": name, "image_size": list(camera.size), "model": model_info,
            **({} if args.static_mask is None else {"static_mask": args.static_mask.to_lists()}),
        })
        index.append({"frame": i, "image": name, "dir": frame_out.name, "points": summary["points"],
                      "valid_fraction": summary["valid_fraction"], "normal": summary["normal"]})
        bar.update(1)
    bar.close()
    if n == 1:
        print(f"wrote gamma/depth/height (.npy, .png), points.ply ({index[0]['points']} points) and summary.json to {out}")
    else:
        _json_dump(out / "index.json", {"input": str(args.image), "frames": index})
        print(f"wrote gamma/depth/height (.npy, .png), points.ply and summary.json for {n} frames to "
              f"{out}/000000 .. {out}/{n - 1:06d}, and {out / 'index.json'}")
    return 0


# ----------------------------------------------------------------------------- train / adapt
def _step_callback(bar: Any) -> Callable[[Any], bool]:
    def on_step(log: Any) -> bool:
        bar.update(1)
        total = log.terms.get("total")
        if total is not None:
            bar.set_postfix(loss=f"{total:.4f}", lr=f"{log.lr:.2e}")
        return False

    return on_step


def _triplet_source(clips: list[Any], size: tuple[int, int], poses: str, *, heldout_fraction: float,
                    quiet: bool, static_mask: Any = None) -> Any:
    """The library's one triplet source over the clips (with the camera's ``static_mask``, a
    :class:`~models.static_mask.StaticMask` or None), with a progress bar for pose estimation."""
    from adaptation.triplets import ClipFrames, TripletSource

    if poses == "given" and not all(c.poses is not None for c in clips):
        bad = next(str(c.root) for c in clips if c.poses is None)
        raise CliError(f"--poses given: clip {bad} has no poses (use --poses estimated)")
    bar = None

    def tick(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = _progress(total, "estimating poses", quiet)
        bar.update(1)

    frames = [replace(ClipFrames.from_clip(c), static_mask=static_mask) for c in clips]
    source = TripletSource(frames, size,
                           SourceConfig(pose_mode=PoseMode(poses), heldout_fraction=heldout_fraction), progress=tick)
    if bar is not None:
        bar.close()
    return source


def _resolved_poses(args: argparse.Namespace, clips: list[Any]) -> str:
    return PoseMode(args.poses).resolve(all(c.poses is not None for c in clips)).value


def _train_config(args: argparse.Namespace, *, freeze_batchnorm: bool) -> Any:
    return TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, checkpoint_every=args.checkpoint_every,
                       seed=args.seed, freeze_batchnorm=freeze_batchnorm)


def _finish_run(args: argparse.Namespace, summary: Any, out: Path) -> None:
    if args.plot and summary.history:
        from models.visualize import plot_loss_curves

        plot_loss_curves(summary.history, args.plot, title=f"gfm {args.command}")
    last = summary.history[-1] if summary.history else {}
    terms = ", ".join(f"{k} {v:.4f}" for k, v in last.items() if k != "step")
    print(f"{args.command}: {summary.steps_done}/{args.steps} steps ({summary.skipped_steps} skipped) in "
          f"{summary.elapsed_s:.1f} s{' (stopped early)' if summary.stopped_early else ''}; last: {terms or 'n/a'}; "
          f"wrote {out}")


def _run_training(
    model: Any, clips: list[Any], args: argparse.Namespace, *, supervised: bool, resume: bool, provenance: dict[str, str]
) -> None:
    from adaptation.adapt import build_posenet
    from adaptation.training import config_dict, self_supervised_step, supervised_depth_step, supervised_gfm_step, train
    from models.gfm import GfM

    is_gfm = isinstance(model, GfM)
    if not supervised and not is_gfm:
        raise CliError("self-supervised training needs a GfM model; depth-only variants train with --supervised")
    poses = "given" if supervised else _resolved_poses(args, clips)
    size = input_size(model.config)
    source = _triplet_source(clips, size, poses, heldout_fraction=0.0, quiet=args.quiet)
    cfg = _train_config(args, freeze_batchnorm=False)  # training, not adaptation: BatchNorm learns too
    posenet = None
    if supervised:
        step_fn = supervised_gfm_step(model) if is_gfm else supervised_depth_step(model)
    else:
        posenet = build_posenet(size) if poses == "learned" else None
        step_fn = self_supervised_step(model, LossConfig(), posenet)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    bar = _progress(args.steps, args.command, args.quiet)
    summary = train(
        model, source, cfg, step_fn, out,
        extra=posenet,
        provenance={**provenance, **config_dict(cfg), "poses": poses,
                    "mode": "supervised" if supervised else "self-supervised",
                    "clips": ",".join(str(c.root) for c in clips)},
        resume=resume, callbacks=[_step_callback(bar)],
    )
    bar.close()
    _finish_run(args, summary, out)


def cmd_train(args: argparse.Namespace) -> int:
    import torch

    from models.checkpoint import load_checkpoint
    from models.registry import build_model, variant_config

    clips = _read_clips(args.clips)
    if args.resume:
        # the run continues with the architecture it was started with
        if args.init or args.width or args.height or args.gamma_range or args.variant != DEFAULT_VARIANT:
            raise CliError("--resume keeps the architecture of --out; drop --variant/--init/--width/--height/--gamma-range")
        if not Path(args.out).is_file():
            raise CliError(f"--resume: no checkpoint to resume at {args.out}")
        model = load_checkpoint(args.out).model
    elif args.init is not None:
        if not Path(args.init).is_file():
            raise CliError(f"--init checkpoint {args.init} does not exist")
        model = load_checkpoint(args.init).model
        if args.width or args.height or args.gamma_range:
            raise CliError("--width/--height/--gamma-range cannot change an --init checkpoint's architecture")
    else:
        torch.manual_seed(args.seed)  # a fresh model's initial weights follow --seed too
        model = build_model(variant_config(args.variant, width=args.width, height=args.height,
                                           gamma_range=tuple(args.gamma_range) if args.gamma_range else None))
    prov = {"command": "gfm train", "encoder": model.config.encoder,
            "variant": "(resumed)" if args.resume else args.variant, "init": args.init or ""}
    _run_training(model, clips, args, supervised=args.supervised, resume=args.resume, provenance=prov)
    return 0


def cmd_adapt(args: argparse.Namespace) -> int:
    from adaptation.adapt import AdaptConfig, AdapterStart, AdaptMode, adapt, weights_digest
    from adaptation.training import config_dict
    from gfm_service.store import sha256_hex
    from models.adapters import adapter_bytes, is_adapter, load_adapter
    from models.checkpoint import load_checkpoint, save_checkpoint
    from models.files import atomic_write_bytes

    parent_path = _checkpoint_path(args.checkpoint)
    if Path(args.out).resolve() == parent_path.resolve():
        raise CliError("--out must differ from --checkpoint (adaptation never overwrites its parent)")
    parent, parent_label = _network(args.checkpoint, args.base)
    # an adapter written here applies to the whole network at the root of the parent's lineage,
    # and an adapter parent's factors go on training there
    start = None
    root_sha = sha256_hex(parent_path.read_bytes())
    if is_adapter(parent_path):
        adapter = load_adapter(parent_path)
        base_path = _base_path(args.base)
        assert base_path is not None, "_network merged the adapter onto a base"
        start, root_sha = AdapterStart(base=load_checkpoint(base_path).model, adapter=adapter), adapter.base_sha256
    clips = [_open_clip(args, args.clip)]
    poses = _resolved_poses(args, clips)
    source = _triplet_source(clips, input_size(parent.config), poses,
                             heldout_fraction=args.heldout_fraction, quiet=args.quiet, static_mask=args.static_mask)
    cfg = AdaptConfig(train=_train_config(args, freeze_batchnorm=True), loss=LossConfig(w_keep=args.keep),
                      device=args.device, mode=AdaptMode(args.adapt_mode), step_weight=args.step_weight)
    bar = _progress(args.steps, args.command, args.quiet)
    outcome = adapt(parent, source, cfg, callbacks=[_step_callback(bar)], start=start)
    bar.close()
    if not outcome.changed:
        raise CliError(f"no update was applied ({outcome.summary.skipped_steps} steps skipped: non-finite loss or "
                       "gradient); nothing written")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    gate = outcome.gate.as_dict() if outcome.gate is not None else None
    provenance = {
        "command": "gfm adapt", "parent": parent_label, "clip": str(args.clip), "poses": poses,
        **_camera_provenance(args), "adapt_mode": cfg.mode.value, "step_weight": str(cfg.step_weight),
        "keep_weight": str(cfg.loss.w_keep),
        **config_dict(cfg.effective_train()), "applied_steps": str(outcome.summary.applied_steps),
        "weights_digest": weights_digest(outcome.model), "gate_passed": str(gate["passed"] if gate else None),
        **({} if args.static_mask is None else {"static_mask": json.dumps(args.static_mask.to_lists())}),
    }
    if outcome.adapter is not None:  # 0.9 MB on the root base; gfm predict --checkpoint takes it as is
        atomic_write_bytes(out, adapter_bytes(outcome.adapter, outcome.model.config, root_sha, provenance))
    else:
        save_checkpoint(out, outcome.model, provenance)
    report = out.with_suffix(".adapt.json")
    _json_dump(report, {"gate": gate, "triplets": outcome.source, "weights_digest": weights_digest(outcome.model),
                        "applied_steps": outcome.summary.applied_steps, "history": outcome.summary.history})
    _finish_run(args, outcome.summary, out)
    if outcome.gate is not None:
        verdict = "ACCEPTED" if outcome.gate.passed else "REJECTED: " + "; ".join(outcome.gate.reasons)
        print(f"gate (held-out triplets, the service's checks): {verdict}; report {report}")
    return 0


def _camera_provenance(args: argparse.Namespace) -> dict[str, str]:
    """The camera options ``gfm adapt`` was given, for the checkpoint's provenance."""
    names = [*_INTRINSICS, "camera_height", "intrinsics_size", "pitch", "roll"]
    given = {n: getattr(args, n) for n in names if getattr(args, n) is not None}
    if "intrinsics_size" in given:
        given["intrinsics_size"] = "{}x{}".format(*given["intrinsics_size"])
    return {f"camera_{n}" if not n.startswith("camera") else n: str(v) for n, v in given.items()}


# ----------------------------------------------------------------------------- eval
def cmd_eval(args: argparse.Namespace) -> int:
    import torch

    from adaptation.evaluation.evaluate import EvalConfig, evaluate_model
    from models.gfm import GfM
    from models.predict import GammaPath, RansacOptions

    clips = _read_clips(args.clips)
    if not any(c.has_ground_truth for c in clips):
        raise CliError("none of the clips has ground truth (synthetic gt/ or KITTI depth_velodyne/)")
    cfg = EvalConfig(
        eigen_crop=args.eigen_crop, max_frames=args.max_frames,
        ransac=RansacOptions(iterations=args.ransac_iterations, threshold=args.ransac_threshold),
    )
    runs: list[tuple[Any, str, GammaPath | None]] = []
    model, label = _load_model(args.checkpoint, args.base)
    runs.append((model, label, None))
    if args.baseline is not None:
        if args.baseline == "self":
            if not isinstance(model, GfM):
                raise CliError("--baseline without a path needs a GfM --checkpoint (it is a depth-only model already)")
            runs.append((model, f"{label} (own depth + RANSAC)", GammaPath.RANSAC))
        else:
            base, base_label = _load_model(args.baseline)
            runs.append((base, base_label, None))
    reports = []
    for m, name, path in runs:
        total = sum(len(c) if args.max_frames is None else min(len(c), args.max_frames) for c in clips)
        bar = _progress(total, "eval", args.quiet)

        def tick(done: int, _total: int, bar: Any = bar) -> None:
            bar.update(done - bar.n)

        with torch.inference_mode():
            reports.append(evaluate_model(m, clips, replace(cfg, gamma_path=path), name=name, progress=tick))
        bar.close()
    if args.json:
        text = json.dumps([r.to_dict() for r in reports] if len(reports) > 1 else reports[0].to_dict(), indent=2, allow_nan=False)
    else:
        text = "\n\n".join(r.format_table() for r in reports)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


# ----------------------------------------------------------------------------- serve
def cmd_serve(args: argparse.Namespace) -> int:
    if getattr(args, "serve_unavailable", None):
        raise CliError(f"the HTTP service is not available in this installation ({args.serve_unavailable})")
    from gfm_service.server import command_line_notes, run_server, settings_from_args

    try:
        settings = settings_from_args(args)
    except ValueError as err:  # pydantic.ValidationError is a ValueError
        raise CliError(f"invalid settings: {' '.join(str(err).split())}") from err
    run_server(settings, command_line_notes(args))  # logs JSON lines, one naming the URL it listens on
    return 0


def _serve_options(p: argparse.ArgumentParser) -> None:
    """The service's own flags (:func:`gfm_service.server.add_serve_arguments`, one definition)."""
    try:
        from gfm_service.server import add_serve_arguments
    except ModuleNotFoundError as err:  # service dependencies missing: `gfm serve` says so when run
        p.set_defaults(serve_unavailable=str(err))
        return
    add_serve_arguments(p)


# ----------------------------------------------------------------------------- parser
def _device(text: str) -> str:
    from adaptation.adapt import DEVICE_PATTERN

    if not re.fullmatch(DEVICE_PATTERN, text):
        raise argparse.ArgumentTypeError(f"{text!r} is not auto, cpu, cuda or cuda:N")
    return text


def _camera_options(p: argparse.ArgumentParser, pixels_of: str, *, required: str, mounting: str) -> None:
    """--fx --fy --cx --cy --camera-height --intrinsics-size --pitch --roll (the API's bounds)."""
    p.add_argument("--fx", type=_positive, default=None, help=f"focal length along x, pixels of {pixels_of} (or of "
                                                              f"--intrinsics-size); --fx --fy --cx --cy --camera-height "
                                                              f"are required {required}")
    p.add_argument("--fy", type=_positive, default=None, help=f"focal length along y, pixels of {pixels_of}")
    p.add_argument("--cx", type=_finite, default=None, help=f"principal point x, pixels of {pixels_of} (pixel centres at "
                                                            "integers; within one image width of the image, as the API)")
    p.add_argument("--cy", type=_finite, default=None, help=f"principal point y, pixels of {pixels_of} (within one image "
                                                            "height of the image)")
    p.add_argument("--intrinsics-size", type=_wxh, default=None, metavar="WxH",
                   help=f"the image size --fx --fy --cx --cy are stated for (default: that of {pixels_of}); refused, "
                        "as by the API (intrinsics_size_mismatch), when the frames are another size")
    p.add_argument("--camera-height", type=_positive, default=None, metavar="H",
                   help="camera height above the road, metres, in [0.05, 100] as the API")
    p.add_argument("--pitch", type=_finite, default=None, help=f"camera mounting pitch, degrees in [-45, 45], > 0 tilted down "
                                                               f"(default: the clip's, else 0); {mounting}")
    p.add_argument("--roll", type=_finite, default=None, help="camera mounting roll, degrees in [-45, 45], > 0 image right "
                                                              "tips down (default: the clip's, else 0)")


def _common() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.add_argument("--threads", type=_count, default=None, metavar="N",
                   help="torch CPU threads (default: torch's choice, or OMP_NUM_THREADS)")
    return p


def _training_options(p: argparse.ArgumentParser, default_lr: float) -> None:
    p.add_argument("--steps", type=_count, required=True, metavar="N", help="optimiser updates to run (a resumed run counts the earlier ones)")
    p.add_argument("--poses", choices=[m.value for m in PoseMode], default=PoseMode.auto.value,
                   help="'given': the clips' own metric poses; 'estimated': two-view geometry (OpenCV) with the metric "
                        "scale from the road plane and the camera height, pairs failing the quality test dropped; "
                        "'learned': a PoseNet trained jointly, its translation anchored to the estimated poses. "
                        "'auto' (default): 'given' when every clip has poses, else 'estimated'")
    p.add_argument("--batch-size", type=_count, default=TrainConfig.batch_size, metavar="B",
                   help=f"triplets per update (default {TrainConfig.batch_size})")
    p.add_argument("--lr", type=_positive, default=default_lr, help=f"peak learning rate of the cosine schedule, AdamW (default {default_lr:g})")
    p.add_argument("--checkpoint-every", type=_count, default=TrainConfig.checkpoint_every, metavar="N",
                   help=f"steps between checkpoints and training-state saves (default {TrainConfig.checkpoint_every})")
    p.add_argument("--seed", type=int, default=TrainConfig.seed,
                   help=f"seed of the triplet sampler and augmentation (default {TrainConfig.seed})")
    p.add_argument("--plot", metavar="PNG", default=None, help="also write the loss curves to this PNG")


def build_parser() -> argparse.ArgumentParser:
    """The ``gfm`` argument parser with all subcommands."""
    from adaptation.adapt import AdaptConfig, AdaptMode
    from adaptation.synthetic import DOMAINS

    common = _common()
    parser = argparse.ArgumentParser(
        prog="gfm", description="Gamma-from-Mono: road-relative geometry (gamma, depth, height) from one camera.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("synth", parents=[common], help="render a synthetic clip with exact ground truth",
                       description="Render a synthetic road clip (frames, camera, poses, exact depth/gamma/height/normal) to a clip directory.")
    p.add_argument("--domain", choices=sorted(DOMAINS), default=None, help="named domain (camera rig + road world); see --list-domains")
    p.add_argument("--frames", type=_count, default=None, metavar="N", help="number of frames (>= 3)")
    p.add_argument("--seed", type=int, default=0, help="world seed: the same seed gives the same clip (default 0)")
    p.add_argument("--out", default=None, metavar="DIR", help="clip directory to create")
    p.add_argument("--width", type=_count, default=640, help="image width in pixels (default 640); intrinsics are scaled to it")
    p.add_argument("--height", type=_count, default=192, help="image height in pixels (default 192)")
    p.add_argument("--overwrite", action="store_true", help="replace DIR if it exists")
    p.add_argument("--list-domains", action="store_true", help="print the domain names with a description and exit")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("predict", parents=[common], help="gamma, depth, height and point cloud of one image",
                       description="Predict gamma, depth and height for one image. Writes gamma.npy, depth.npy, height.npy, "
                                   "valid.npy (at the model's input size), colourised PNGs, points.ply and summary.json.")
    p.add_argument("image", metavar="IMAGE", help="input image (any format OpenCV reads), or a folder of images, a video "
                                                  "(.mp4, .avi, ...) or a clip directory: then every frame is predicted, "
                                                  "into OUT/000000, OUT/000001, ... and OUT/index.json")
    _camera_options(p, "IMAGE", required="for an image, a folder or a video; on a gfm/KITTI clip they override its own",
                    mounting="gives the reference normal reported next to the predicted one (and 'up' for depth-only "
                             "models)")
    p.add_argument("--checkpoint", default=None, metavar="C", help="model checkpoint or adapter file (.safetensors); "
                   "default: the shipped base weights")
    p.add_argument("--base", default=None, metavar="B", help="when C is an adapter file: the whole checkpoint it was "
                   "made on (default: the shipped base weights)")
    p.add_argument("--width", type=_size, default=None, help="run the model at this input width (multiple of 32; default: the checkpoint's)")
    p.add_argument("--height", type=_size, default=None, help="run the model at this input height (multiple of 32; default: the checkpoint's)")
    p.add_argument("--max-depth", type=_positive, default=80.0, help="depth colour-map maximum and farthest point in points.ply, metres (default 80)")
    _static_mask_option(p, "its pixels are not valid (no depth, height or point), as POST /v1/infer serves a camera with one")
    p.add_argument("--runtime", choices=("torch", "auto", "onnx"), default="torch",
                   help="'torch' (default); 'auto' as the service's GFM_RUNTIME default (ONNX Runtime on a CPU for the "
                        "encoders it is faster for); 'onnx': ONNX Runtime for every GfM. Maps match torch to 1e-4 in gamma")
    p.add_argument("--onnx-dir", default=str(Path.home() / ".cache" / "gfm" / "onnx"), metavar="DIR",
                   help="where ONNX exports are kept, one per checkpoint and size (default ~/.cache/gfm/onnx; a "
                        "service's <data_dir>/onnx shares its exports)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("train", parents=[common], help="train a model on clips (self-supervised, or supervised on synthetic GT)",
                       description="Train a GfM on clips. Self-supervised by default (the shared adaptation step); --supervised uses "
                                   "synthetic ground truth (base-weight pretraining only). Resumable with --resume.")
    p.add_argument("--clips", nargs="+", required=True, metavar="DIR", help="clip directories (gfm clips, KITTI sequences)")
    p.add_argument("--out", required=True, metavar="C", help="checkpoint to write (.safetensors); the training state goes beside it")
    p.add_argument("--supervised", action="store_true", help="train on synthetic ground truth (GfM: cross-entropy on the gamma logits + "
                                                             "normal; depth-only variants: L1 on log depth) instead of the self-supervised losses")
    p.add_argument("--resume", action="store_true", help="continue from --out and its training state, with the architecture --out records "
                        "(--variant/--init/--width/--height/--gamma-range are not allowed)")
    p.add_argument("--variant", default=DEFAULT_VARIANT,
                   help=f"registered model variant to start from (default {DEFAULT_VARIANT})")
    p.add_argument("--init", default=None, metavar="C", help="start from this checkpoint's weights instead of a fresh --variant")
    p.add_argument("--width", type=_size, default=None, help="model input width (multiple of 32; default: the variant's nominal size)")
    p.add_argument("--height", type=_size, default=None, help="model input height (multiple of 32; default: the variant's nominal size)")
    p.add_argument("--gamma-range", type=_finite, nargs=2, default=None, metavar=("MIN", "MAX"),
                   help="gamma output range of a fresh model (default: the variant's, e.g. -0.1 5.0)")
    _training_options(p, default_lr=BASE_TRAINING_LR)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("adapt", parents=[common], help="self-supervised fine-tuning of a checkpoint on one clip",
                       description="Adapt a checkpoint to a camera with its own unlabeled clip, through the shared adaptation "
                                   "step (the same code the service runs). Writes a new checkpoint; never overwrites the parent.")
    p.add_argument("--checkpoint", default=None, metavar="C", help="parent checkpoint or adapter file (default: the "
                   "shipped base weights)")
    p.add_argument("--base", default=None, metavar="B", help="when C is an adapter file: the whole checkpoint it was "
                   "made on (default: the shipped base weights)")
    p.add_argument("--clip", required=True, metavar="DIR", help="the target camera's clip: a gfm clip, a KITTI sequence, "
                                                                "a folder of images or a video (.mp4, .avi, ...)")
    _camera_options(p, "the clip's frames", required="for a folder of images or a video; on a gfm/KITTI clip they "
                                                        "override its own",
                    mounting="gives the reference normal the gate's normal check compares with")
    _static_mask_option(p, "no pose, loss or gate check looks there")
    p.add_argument("--out", required=True, metavar="C2", help="adapted checkpoint to write (and C2's .adapt.json: "
                                                              "gate report, triplets, loss history)")
    p.add_argument("--adapt-mode", choices=[m.value for m in AdaptMode], default=AdaptConfig.mode.value,
                   help=f"adapter: train the adapter's parameters and write a 0.9 MB adapter file on the parent's base "
                        f"(default: {AdaptConfig.mode.value}); full: every weight, a whole checkpoint")
    p.add_argument("--step-weight", type=_unit_interval, default=AdaptConfig.step_weight, metavar="W",
                   help="keep W of the job's step: the candidate is parent + W (trained - parent); 1 / (n + 1) for "
                        "the n-th adaptation of a camera keeps it the running mean of its jobs (default: 1)")
    p.add_argument("--keep", type=_non_negative, default=LossConfig.w_keep, metavar="W",
                   help="weight of L_keep: hold the pixels the clip moves by under a pixel (a creeping camera, the "
                        "view around the focus of expansion) to the parent's prediction (default 0, the paper's "
                        "objective; what 1 gains and costs: benchmarks/results/keep/)")
    p.add_argument("--device", type=_device, default="auto",
                   help="where the training steps run: auto (a GPU when torch sees one, else the CPU), cpu, cuda, cuda:N")
    p.add_argument("--heldout-fraction", type=float, default=SourceConfig.heldout_fraction, metavar="F",
                   help=f"share of the clip's usable triplets held out for the gate (default "
                        f"{SourceConfig.heldout_fraction}, as the service)")
    _training_options(p, default_lr=TrainConfig.lr)
    p.set_defaults(func=cmd_adapt, resume=False)

    p = sub.add_parser("eval", parents=[common], help="depth and gamma metrics per range bin on clips with ground truth",
                       description="Evaluate a checkpoint on clips with ground truth: metric depth (headline), median-scaled depth "
                                   "(labelled) and gamma metrics for GT depth <= 20/40/60/80 m.")
    p.add_argument("--checkpoint", default=None, metavar="C", help="checkpoint or adapter file to evaluate (GfM: predicted gamma; depth-only: RANSAC gamma); "
                                                                   "default: the shipped base weights")
    p.add_argument("--base", default=None, metavar="B", help="when C is an adapter file: the whole checkpoint it was "
                   "made on (default: the shipped base weights)")
    p.add_argument("--clips", nargs="+", required=True, metavar="DIR", help="clip directories with ground truth")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--baseline", nargs="?", const="self", default=None, metavar="C",
                   help="also evaluate a depth + RANSAC baseline: a depth-only checkpoint C, or, without C, the main "
                        "checkpoint's own depth turned into gamma by RANSAC")
    p.add_argument("--max-frames", type=_count, default=None, metavar="N", help="at most N evenly spaced frames per clip")
    p.add_argument("--eigen-crop", action="store_true", help="restrict to the Garg/Eigen crop (KITTI protocol)")
    p.add_argument("--ransac-iterations", type=_count, default=10_000, metavar="N", help="RANSAC hypotheses (default 10000, the paper's)")
    p.add_argument("--ransac-threshold", type=_positive, default=0.01, metavar="M", help="RANSAC inlier distance, metres (default 0.01)")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the printed result to FILE")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("serve", parents=[common], help="run the HTTP service",
                       description="Run the gfm service. Options not given here come from GFM_* environment variables.")
    _serve_options(p)
    p.set_defaults(func=cmd_serve)
    return parser


def _user_error_types() -> tuple[type[BaseException], ...]:
    """Exceptions that mean bad input: library ValueErrors (ClipError, CheckpointError,
    GeometryInputError, ConfigError are all ValueErrors) and file-system errors."""
    return (CliError, ValueError, OSError)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``gfm``; returns the exit status (0 ok, 2 user error, 1 internal error)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    debug = os.environ.get("GFM_DEBUG", "") not in ("", "0")
    try:
        return int(args.func(args))
    except _user_error_types() as err:
        if debug:
            traceback.print_exc()
        msg = " ".join(str(err).split()) or type(err).__name__
        print(f"gfm {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"gfm {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a bug: still one line unless GFM_DEBUG is set
        if debug:
            traceback.print_exc()
        print(f"gfm {args.command}: internal error: {type(err).__name__}: {err} (set GFM_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
