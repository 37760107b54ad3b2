"""Inference and adaptation speed on this CPU, against its peak measured in the same run.

    python benchmarks/speed_benchmark.py [--threads 2 --rounds 30]

For each GfM variant at 640x192 (the paper's size) and 320x96 (the shipped weights'): FLOPs
per frame (torch.utils.flop_counter), and the forward latency of each runtime: torch eager
(no_grad), inference mode, channels-last, torch.compile (640x192), ONNX Runtime (the
service's CPU default, :mod:`models.onnx_runtime`), ONNX Runtime with an int8 encoder
(``benchmarks/onnx_int8.py``, 640x192) and ONNX Runtime on a batch of 4 (per frame). The
runtimes are timed **interleaved** (one call of each per round, ``--rounds`` rounds), so
load from other processes on the shared cores hits them alike; each reports median, p10 and
p90. Each is checked against the torch eager reference on a random image (max |delta
gamma|, the bar is 1e-4) and on a rendered kitti-like frame (max and mean |delta gamma|, and
the max distance to the float64 forward, against torch float32's own; a runtime *matches*
when it meets the random-image bar and, on the frame, is within 2x torch's distance to
float64 with a mean difference below 1e-5: ``tests/models/test_onnx_runtime.py`` says why). The matmul and 3x3
convolution peak is measured before and after the inference tables. Then the
self-supervised adaptation step at both sizes. Writes benchmarks/results/speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from onnx_int8 import calibration_frames, quantize_encoder_int8
from torch.utils.flop_counter import FlopCounterMode

from adaptation.batch import TripletBatch
from adaptation.losses import LossConfig
from adaptation.step import adaptation_step
from adaptation.synthetic.domains import render_clip
from models.checkpoint import load_checkpoint
from models.config import GfMConfig
from models.images import image_tensor
from models.onnx_runtime import OnnxRuntime, cached_onnx
from models.predict import for_inference
from models.registry import build_model, default_weights_path

RESULTS = Path(__file__).resolve().parent / "results"
MATCH_TOL = 1e-4
MEAN_TOL = 1e-5
SIZES = ((640, 192), (320, 96))

Forward = Callable[[torch.Tensor], torch.Tensor]
"""``(B, 3, H, W)`` -> gamma ``(B, 1, H, W)``."""


def spread(samples_s: list[float], frames: int = 1) -> dict[str, float]:
    """Median, p10, p90 (ms per frame) and fps at the median of repeated timings."""
    a = np.asarray(samples_s) * 1e3 / frames
    med = float(np.median(a))
    return {"n": int(a.size), "ms": med, "p10_ms": float(np.percentile(a, 10)), "p90_ms": float(np.percentile(a, 90)),
            "fps": 1e3 / med}


def interleaved(fns: dict[str, Callable[[], object]], rounds: int, warmup: int = 2) -> dict[str, list[float]]:
    """Seconds per call of each function, one call of each per round, in turn."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
    return times


def measured_peak_gflops(rounds: int) -> dict[str, float]:
    """What this CPU sustains on the two kernels a convnet is made of (median of ``rounds``)."""
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    x, w = torch.randn(1, 64, 96, 320), torch.randn(64, 64, 3, 3)
    t = interleaved({"matmul": lambda: a @ b, "conv": lambda: F.conv2d(x, w, padding=1)}, rounds)
    return {"matmul_1024": 2 * 1024**3 / float(np.median(t["matmul"])) / 1e9,
            "conv3x3_64ch": 2 * 64 * 64 * 9 * 96 * 320 / float(np.median(t["conv"])) / 1e9}


def count_flops(model: torch.nn.Module, x: torch.Tensor) -> int:
    with FlopCounterMode(display=False) as counter, torch.inference_mode():
        model(x, num_scales=1)
    return counter.get_total_flops()


def torch_forward(model: torch.nn.Module, inference: bool, channels_last: bool = False) -> Forward:
    def call(x: torch.Tensor) -> torch.Tensor:
        if channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode() if inference else torch.no_grad():
            return model(x, num_scales=1).gamma[0].float()
    return call


def onnx_forward(runtime: OnnxRuntime) -> Forward:
    return lambda x: runtime.forward(x)[0]


def runtimes(variant: str, width: int, height: int, x: torch.Tensor, workdir: Path, threads: int,
             try_compile: bool, int8: bool) -> tuple[dict[str, Forward], dict[str, str], dict[str, float]]:
    """The forwards to time, errors of those that could not be built, and build times (s)."""
    model = load_checkpoint(default_weights_path(variant)).model.eval()
    cl_model = for_inference(load_checkpoint(default_weights_path(variant)).model)
    fns: dict[str, Forward] = {
        "torch_eager_no_grad": torch_forward(model, False),
        "torch_inference_mode": torch_forward(model, True),
        "torch_channels_last": torch_forward(cl_model, True, channels_last=True),
    }
    errors: dict[str, str] = {}
    build_s: dict[str, float] = {}
    if try_compile:
        try:
            t = time.perf_counter()
            fns["torch_compile"] = torch_forward(torch.compile(cl_model), True, channels_last=True)
            fns["torch_compile"](x)
            build_s["torch_compile"] = time.perf_counter() - t
        except Exception as e:  # noqa: BLE001 - report why compile is unavailable, keep measuring
            errors["torch_compile"] = str(e)[:300]
    t = time.perf_counter()
    path = cached_onnx(model, variant, width, height, workdir)
    build_s["onnxruntime"] = time.perf_counter() - t
    ort_rt = OnnxRuntime(path, model.config, threads=threads)
    fns["onnxruntime"] = onnx_forward(ort_rt)
    fns["onnxruntime_batch4"] = lambda x: ort_rt.forward(x.repeat(4, 1, 1, 1))[0][:1]
    if int8:
        t = time.perf_counter()
        q_path = workdir / f"{variant}-{width}x{height}-int8.onnx"
        quantize_encoder_int8(path, q_path, calibration_frames(width, height))
        build_s["onnxruntime_int8_encoder"] = time.perf_counter() - t
        fns["onnxruntime_int8_encoder"] = onnx_forward(OnnxRuntime(q_path, model.config, threads=threads))
    return fns, errors, build_s


def inference_table(variant: str, width: int, height: int, args: argparse.Namespace, workdir: Path) -> dict:
    frame = render_clip("kitti-like", 3, seed=2, width=width, height=height)[1]
    x = image_tensor(frame.image)
    flops = count_flops(build_model(variant).eval(), x)
    big = width == SIZES[0][0]
    fns, errors, build_s = runtimes(variant, width, height, x, workdir, args.threads,
                                    try_compile=big and not args.no_compile, int8=big)
    x_rand = torch.rand(1, 3, height, width, generator=torch.Generator().manual_seed(0))
    eager = fns["torch_eager_no_grad"]
    reference, reference_rand = eager(x), eager(x_rand)
    exact = torch_forward(load_checkpoint(default_weights_path(variant)).model.eval().double(), True)(x.double())
    eager_to_exact = float((reference - exact).abs().max())
    times = interleaved({name: (lambda fn=fn: fn(x)) for name, fn in fns.items()}, args.rounds)
    modes: dict[str, dict] = {name: {"error": e} for name, e in errors.items()}
    for name, fn in fns.items():
        out = fn(x)
        diff, to_exact = (out - reference).abs(), float((out - exact).abs().max())
        rand_diff = float((fn(x_rand) - reference_rand).abs().max())
        frames = 4 if name.endswith("_batch4") else 1
        modes[name] = {**spread(times[name], frames), "max_abs_gamma_diff_random": rand_diff,
                       "max_abs_gamma_diff": float(diff.max()), "mean_abs_gamma_diff": float(diff.mean()),
                       "max_abs_gamma_diff_to_float64": to_exact,
                       "matches_reference": (rand_diff <= MATCH_TOL and to_exact <= 2 * eager_to_exact
                                             and float(diff.mean()) <= MEAN_TOL),
                       **({"build_s": build_s[name]} if name in build_s else {})}
    best_name = min((k for k, m in modes.items() if m.get("matches_reference") and not k.endswith("_batch4")),
                    key=lambda k: modes[k]["ms"])
    return {"gflops_per_frame": flops / 1e9, "eager_max_abs_gamma_diff_to_float64": eager_to_exact, "modes": modes,
            "best_matching_mode": best_name,
            "achieved_gflops_best": flops / 1e9 / (modes[best_name]["ms"] / 1e3)}


def adaptation_speed(variant: str, width: int, height: int, batch_size: int, steps: int) -> dict[str, float]:
    cfg = build_model(variant).config
    model = build_model(GfMConfig(**{**cfg.to_dict(), "height": height, "width": width}))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    K = torch.tensor([[[0.6 * width, 0, width / 2], [0, 0.6 * width, height / 2], [0, 0, 1]]]).repeat(batch_size, 1, 1)
    poses = torch.eye(4).repeat(batch_size, 2, 1, 1)
    poses[:, 0, 2, 3], poses[:, 1, 2, 3] = 1.0, -1.0
    batch = TripletBatch(frames=torch.rand(batch_size, 3, 3, height, width), K=K,
                         camera_height=torch.full((batch_size,), 1.5),
                         normal_ref=torch.tensor([[0.0, -1.0, 0.0]]).repeat(batch_size, 1), poses=poses)
    loss_cfg = LossConfig(use_homography_loss=True)
    t = interleaved({"step": lambda: adaptation_step(model, batch, opt, loss_cfg)}, steps, warmup=1)["step"]
    s = spread(t)
    return {"s_per_step": s["ms"] / 1e3, "p10_s": s["p10_ms"] / 1e3, "p90_s": s["p90_ms"] / 1e3,
            "triplets_per_s": batch_size / (s["ms"] / 1e3), "batch_size": batch_size, "size": f"{width}x{height}"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=30, help="interleaved timing rounds per table")
    p.add_argument("--adaptation-steps", type=int, default=5)
    p.add_argument("--no-compile", action="store_true", help="skip torch.compile")
    p.add_argument("--out", type=Path, default=RESULTS / "speed.json")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    results: dict[str, object] = {
        "threads": args.threads, "cpu_count": os.cpu_count(), "torch": torch.__version__,
        "onnxruntime": __import__("onnxruntime").__version__, "rounds": args.rounds,
        "peak_gflops": measured_peak_gflops(args.rounds), "inference": {}, "adaptation": [],
    }
    with tempfile.TemporaryDirectory(prefix="gfm-speed-") as tmp:
        for variant in ("gfm-effnet-lite0", "gfm-lite-mono-8m"):
            for width, height in SIZES:
                entry = inference_table(variant, width, height, args, Path(tmp))
                results["inference"][f"{variant}@{width}x{height}"] = entry
                print(variant, width, height, {k: round(m.get("ms", -1), 1) for k, m in entry["modes"].items()},
                      flush=True)
    results["peak_gflops_after"] = measured_peak_gflops(args.rounds)
    for variant in ("gfm-effnet-lite0", "gfm-lite-mono-8m"):
        for width, height in SIZES:
            results["adaptation"].append(
                {"variant": variant, **adaptation_speed(variant, width, height, 2, args.adaptation_steps)})
    results["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    results["load_average_1_5_15"] = {"before": [round(v, 2) for v in load_before],
                                      "after": [round(v, 2) for v in os.getloadavg()]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    print(json.dumps(results["peak_gflops"]), f"peak RSS {results['peak_rss_mb']:.0f} MB")


if __name__ == "__main__":
    main()
