"""Does self-supervised adaptation work, and does the gate know when it did not?

    python benchmarks/adaptation_benchmark.py --targets kitti --modes given estimated learned --seeds 0 1 2
    python benchmarks/adaptation_benchmark.py --adapt-mode full ...   # every weight, not the adapter

One run = one target (a held-out synthetic domain or KITTI odometry 04), one pose mode
(given / estimated / learned) and one seed, through the library's one entry point
``adaptation.adapt.adapt`` (the code the service worker and ``gfm adapt`` run: triplet
source, loop, gate). Each run records the ground-truth metrics before and after on frames
it never adapted on, the gate's decision with every check, and whether the gate agreed
with the ground truth. Each run is one JSON file in ``--out`` (so several processes can
share the work); ``benchmarks/write_report.py`` aggregates them (mean and spread over seeds).

Synthetic targets adapt on a clip of world seed ``100 + seed`` and are scored on world
seed 999 (never adapted on). KITTI adapts on frames 0-40 and is scored on 41-50 against
LiDAR (Eigen crop, 80 m cap). ``--baseline`` also adapts the depth-only model (+ RANSAC
gamma) with given poses on KITTI, through the same loop (no gate: it is not a GfM).

``--adapt-mode`` picks what is trained (:class:`models.adapters.AdaptMode`: ``adapter``, the
default, or ``full``); each result records the canary drift the gate measured (forgetting),
the time per step, the process's peak memory and the size of the version it would store.
Adapter runs go to ``gfm-<target>-<mode>-adapter-lr<scale>-seed<S>.json``, full runs keep the
``gfm-<target>-<mode>-seed<S>.json`` names.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import time
from dataclasses import replace
from pathlib import Path

import torch
from benchmarks_common import KITTI, RESULTS, overrides, summarise, synthetic_clip, write_json

from adaptation.adapt import AdaptConfig, AdaptMode, adapt
from adaptation.data.clips import Clip, read_clip
from adaptation.evaluation.evaluate import EvalConfig, evaluate_model
from adaptation.losses import LossConfig
from adaptation.synthetic.domains import HELD_OUT_DOMAINS
from adaptation.training import TrainConfig, self_supervised_step, train
from adaptation.triplets import ClipFrames, PoseMode, SourceConfig, TripletSource
from models.adapters import adapter_bytes
from models.checkpoint import checkpoint_bytes, load_checkpoint, save_checkpoint
from models.config import input_size

NOISE = 0.02
"""A ground-truth metric moving by less than 2 % is 'unchanged' (the run-to-run spread)."""


def clips_for(target: str, seed: int, size: tuple[int, int], data: Path, adapt_frames: int) -> tuple[Clip, Clip, EvalConfig]:
    """(adaptation clip, evaluation clip, evaluation options) of a target."""
    if target == "kitti":
        kitti = read_clip(KITTI)
        return kitti.frames(0, 41), kitti.frames(41, 51), EvalConfig(eigen_crop=True)
    return (synthetic_clip(data, target, adapt_frames, 100 + seed, 640, 192),
            synthetic_clip(data, target, 8, 999, 640, 192), EvalConfig())


def verdict(before: dict, after: dict) -> str:
    """'better' when gamma Abs Diff and depth Abs Rel both improve beyond the noise,
    'worse' when either gets worse beyond it, else 'unchanged'."""
    changes = [(after["le80m"][k] - before["le80m"][k]) / max(before["le80m"][k], 1e-9)
               for k in ("gamma_abs_diff", "depth_abs_rel")]
    if any(c > NOISE for c in changes):
        return "worse"
    if all(c < -NOISE for c in changes):
        return "better"
    return "unchanged"


def run_gfm(checkpoint: Path, target: str, mode: str, seed: int, args: argparse.Namespace) -> dict[str, object]:
    parent = load_checkpoint(checkpoint).model
    size = input_size(parent.config)
    adapt_clip, eval_clip, eval_cfg = clips_for(target, seed, size, args.data, args.adapt_frames)
    before = summarise(evaluate_model(parent, [eval_clip], eval_cfg, name="parent"))
    t0 = time.perf_counter()
    source = TripletSource([ClipFrames.from_clip(adapt_clip)], size,
                           SourceConfig(pose_mode=PoseMode(mode)))
    prepare_s = time.perf_counter() - t0
    train_cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=seed, checkpoint_every=10**9)
    loss_cfg = LossConfig()
    train_cfg = replace(train_cfg, **overrides(args.train))
    loss_cfg = replace(loss_cfg, **overrides(args.loss))
    cfg = AdaptConfig(train=train_cfg, loss=loss_cfg, mode=AdaptMode(args.adapt_mode),
                      adapter_lr_scale=args.adapter_lr_scale)
    outcome = adapt(parent, source, cfg)
    if cfg.mode is AdaptMode.adapter:
        base_sha = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
        version_bytes = len(adapter_bytes(outcome.adapter, outcome.model.config, base_sha, {}))
    else:
        version_bytes = len(checkpoint_bytes(outcome.model, {}))
    if args.save_models is not None:
        args.save_models.mkdir(parents=True, exist_ok=True)
        save_checkpoint(args.save_models / f"{target}-{mode}-seed{seed}.safetensors", outcome.model,
                        {"benchmark": "adaptation", "target": target, "mode": mode, "seed": str(seed)})
    after = summarise(evaluate_model(outcome.model, [eval_clip], eval_cfg, name="adapted"))
    gate = outcome.gate.as_dict() if outcome.gate is not None else None
    truth = verdict(before, after)
    agrees = None if gate is None else (gate["passed"] == (truth == "better")) or truth == "unchanged"
    return {
        "target": target, "mode": mode, "seed": seed, "model": checkpoint.name, "steps": args.steps,
        "before": before, "after": after, "gate": gate, "ground_truth_verdict": truth, "gate_agrees": agrees,
        "source": outcome.source, "loss_overrides": args.loss, "train_overrides": args.train, "prepare_s": prepare_s, "adapt_wall_s": outcome.summary.elapsed_s,
        "applied_steps": outcome.summary.applied_steps, "adapt_mode": cfg.mode.value,
        "adapter_lr_scale": cfg.adapter_lr_scale if cfg.mode is AdaptMode.adapter else None,
        "lr": cfg.effective_train().lr, "step_s": outcome.summary.elapsed_s / max(outcome.summary.steps_done, 1),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, "version_bytes": version_bytes,
        "loss_curve": [h["total"] for h in outcome.summary.history],
        "photo_curve": [h["photo_depth"] for h in outcome.summary.history],
        "keep_fraction": sum(h.get("keep_fraction", 0.0) for h in outcome.summary.history) / max(len(outcome.summary.history), 1),
    }


def run_baseline(checkpoint: Path, seed: int, args: argparse.Namespace) -> dict[str, object]:
    """The depth-only model adapted on KITTI with given poses through the same loop and source."""
    model = load_checkpoint(checkpoint).model
    size = input_size(model.config)
    adapt_clip, eval_clip, eval_cfg = clips_for("kitti", seed, size, args.data, args.adapt_frames)
    before = summarise(evaluate_model(model, [eval_clip], eval_cfg, name="parent"))
    torch.manual_seed(seed)
    source = TripletSource([ClipFrames.from_clip(adapt_clip)], size,
                           SourceConfig(pose_mode=PoseMode.given))
    summary = train(model, source, TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=seed,
                                               checkpoint_every=10**9), self_supervised_step(model, LossConfig()))
    after = summarise(evaluate_model(model, [eval_clip], eval_cfg, name="adapted"))
    return {"target": "kitti", "mode": "given", "seed": seed, "model": checkpoint.name, "steps": args.steps,
            "before": before, "after": after, "adapt_wall_s": summary.elapsed_s,
            "ground_truth_verdict": verdict(before, after)}


def _mode_tag(args: argparse.Namespace) -> str:
    """The result file's tag of the adaptation mode ("" for full, the historical names)."""
    if args.adapt_mode == AdaptMode.full.value:
        return ""
    return f"-adapter-lr{args.adapter_lr_scale:g}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--gfm", type=Path, default=Path("models/weights/gfm-effnet-lite0.safetensors"))
    p.add_argument("--baseline", type=Path, default=None, help="depth-only checkpoint to adapt on KITTI too")
    p.add_argument("--targets", nargs="+", default=[*HELD_OUT_DOMAINS, "kitti"])
    p.add_argument("--modes", nargs="+", default=["given", "estimated", "learned"], choices=[m.value for m in PoseMode if m is not PoseMode.auto])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--lr", type=float, default=TrainConfig.lr)
    p.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    p.add_argument("--adapt-frames", type=int, default=24)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--data", type=Path, default=Path("runs/bench-data"))
    p.add_argument("--out", type=Path, default=RESULTS / "adaptation")
    p.add_argument("--skip-existing", action="store_true", help="leave runs whose result file exists (resume)")
    p.add_argument("--save-models", type=Path, default=None, help="also write each adapted checkpoint here")
    p.add_argument("--loss", nargs="*", default=[], metavar="FIELD=VALUE", help="LossConfig overrides (ablations)")
    p.add_argument("--train", nargs="*", default=[], metavar="FIELD=VALUE", help="TrainConfig overrides (ablations)")
    p.add_argument("--adapt-mode", choices=[m.value for m in AdaptMode], default=AdaptMode.adapter.value,
                   help="train the adapter's parameters (default) or every weight")
    p.add_argument("--adapter-lr-scale", type=float, default=AdaptConfig.adapter_lr_scale,
                   help=f"adapter mode's learning-rate multiplier (default {AdaptConfig.adapter_lr_scale:g})")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    for seed in args.seeds:
        if args.baseline is not None and not (args.skip_existing
                                              and (args.out / f"baseline-kitti-given-seed{seed}.json").exists()):
            result = run_baseline(args.baseline, seed, args)
            write_json(args.out / f"baseline-kitti-given-seed{seed}.json", result)
            print(json.dumps({k: result[k] for k in ("target", "mode", "seed", "ground_truth_verdict")}))
        for target in args.targets:
            for mode in args.modes:
                out = args.out / f"gfm-{target}-{mode}{_mode_tag(args)}-seed{seed}.json"
                if args.skip_existing and out.exists():
                    continue
                result = run_gfm(args.gfm, target, mode, seed, args)
                write_json(out, result)
                b, a = result["before"]["le80m"], result["after"]["le80m"]
                print(json.dumps({"target": target, "mode": mode, "seed": seed,
                                  "gamma_abs_diff": [round(b["gamma_abs_diff"], 4), round(a["gamma_abs_diff"], 4)],
                                  "gamma_delta1": [round(b["gamma_delta1"], 3), round(a["gamma_delta1"], 3)],
                                  "depth_abs_rel": [round(b["depth_abs_rel"], 3), round(a["depth_abs_rel"], 3)],
                                  "normal_deg": [result["before"]["normal_error_deg"], result["after"]["normal_error_deg"]],
                                  "gate": None if result["gate"] is None else result["gate"]["passed"],
                                  "truth": result["ground_truth_verdict"], "wall_s": round(result["adapt_wall_s"], 1)}),
                      flush=True)


if __name__ == "__main__":
    main()
