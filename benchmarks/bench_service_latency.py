"""Service latency and throughput over HTTP at 640x192: single requests, 1/4/16 concurrent
clients with and without micro-batching, idle and while an adaptation job runs, and a
camera stream at 10 fps with inference on.

Starts the real server (``python -m gfm_service.server``) on a free loopback port with a
temporary data directory, once per configuration (``GFM_BATCH_WINDOW_MS`` 0 and
``--window-ms``), renders a synthetic kitti-like clip at the model size, and measures:

- ``forward``: the bare network forward in this process, torch channels-last and ONNX Runtime;
- ``http_json`` / ``http_npz``: ``POST /v1/infer`` one request at a time (all four maps as
  base64 .npy in JSON, or an .npz body), and ``http_json_during_adaptation``;
- ``concurrency``: ``--seconds`` of closed-loop clients (each sends its next request when
  the last one returned, .npz responses) at 1, 4 and 16 clients: requests per second,
  p50/p95 latency; idle and with an adaptation job running on the worker; three layouts: no
  batching and batching with ``--threads`` intra-op threads per forward, and one thread per
  request (``GFM_API_TORCH_THREADS=1``: concurrent requests run side by side);
- ``stream``: ``POST /v1/cameras/{id}/frames`` with ``infer=true`` scheduled at 10 fps
  (open loop, up to 4 uploads in flight) for ``--seconds``: achieved frame rate, latency,
  how far completions lag behind the schedule.

The ONNX graph of the base version is exported before the server starts (what the service
does when a version is first loaded, in the background), so every request runs on the
runtime under test. Clients run on the same 2 cores as the server: their decoding is part
of the cost. Writes ``benchmarks/results/service_latency.json``.

Usage: ``python benchmarks/bench_service_latency.py [--seconds 12] [--runtime onnx] [--window-ms 5]``
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch

from adaptation.synthetic.domains import render_clip
from gfm_service.client import GfMClient
from gfm_service.services.weights import base_weights, load_weights
from gfm_service.settings import Settings
from models.images import png_bytes
from models.onnx_runtime import OnnxRuntime, cached_onnx
from models.predict import for_inference

REPO = Path(__file__).resolve().parents[1]
CLIENTS = (1, 4, 16)
STREAM_FPS = 10.0


def _stats(samples_ms: list[float]) -> dict[str, float]:
    a = np.asarray(samples_ms)
    return {"n": int(a.size), "p50_ms": round(float(np.percentile(a, 50)), 2),
            "p95_ms": round(float(np.percentile(a, 95)), 2), "mean_ms": round(float(a.mean()), 2)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _timed(fn: Callable[[], object], n: int, warmup: int = 3) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000.0)
    return out


def closed_loop(base_url: str, clients: int, seconds: float, request: Callable[[GfMClient], object]) -> dict:
    """``clients`` threads, each with its own connection, sending back to back for ``seconds``
    (after one warm-up request each): throughput and latency."""
    latencies: list[float] = []
    lock = threading.Lock()
    start = threading.Barrier(clients + 1)
    stop_at: list[float] = []

    def run() -> None:
        with GfMClient(base_url, timeout=300) as c:
            request(c)
            start.wait()
            while time.perf_counter() < stop_at[0]:
                t = time.perf_counter()
                request(c)
                with lock:
                    latencies.append((time.perf_counter() - t) * 1000.0)

    threads = [threading.Thread(target=run) for _ in range(clients)]
    for t in threads:
        t.start()
    stop_at.append(time.perf_counter() + 3600)  # placeholder until all are warm
    start.wait()
    t0 = time.perf_counter()
    stop_at[0] = t0 + seconds
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - t0
    return {"clients": clients, "requests": len(latencies), "seconds": round(elapsed, 2),
            "requests_per_s": round(len(latencies) / elapsed, 2), **_stats(latencies)}


def stream_at_rate(base_url: str, camera_id: str, images: list[bytes], seconds: float, fps: float) -> dict:
    """Frames with ``infer=true`` on a fixed schedule; does the service keep up?"""
    n = int(seconds * fps)
    done: list[tuple[float, float]] = []  # (scheduled, finished) since t0
    lock = threading.Lock()
    local = threading.local()

    def send(i: int, t0: float) -> None:
        if not hasattr(local, "client"):
            local.client = GfMClient(base_url, timeout=300)
        scheduled = i / fps
        delay = t0 + scheduled - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        local.client.post_frame(camera_id, images[i % len(images)], timestamp=scheduled, infer=True)
        with lock:
            done.append((scheduled, time.perf_counter() - t0))

    t0 = time.perf_counter() + 0.5
    with ThreadPoolExecutor(max_workers=4) as pool:
        list(pool.map(lambda i: send(i, t0), range(n)))
    finished = sorted(f for _, f in done)
    lag = [f - s for s, f in done]
    span = finished[-1] - finished[0]
    return {"frames": n, "target_fps": fps, "achieved_fps": round((n - 1) / span, 2) if span > 0 else None,
            "latency": _stats([x * 1000.0 for x in lag]), "max_lag_s": round(max(lag), 3),
            "keeps_up": bool(span <= (n - 1) / fps + 1.0 and max(lag) < 1.0)}


def start_server(data_dir: Path, env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    log = open(data_dir / f"server-{port}.log", "ab")
    proc = subprocess.Popen([sys.executable, "-m", "gfm_service.server", "--data-dir", str(data_dir),
                             "--port", str(port)], cwd=REPO, env={**os.environ, **env}, stdout=log,
                            stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    client = GfMClient(url, timeout=120)
    deadline = time.monotonic() + 300
    while True:
        try:
            if client.readyz()["ready"]:
                return proc, url
        except Exception:  # noqa: BLE001 - not up yet
            pass
        if time.monotonic() > deadline or proc.poll() is not None:
            raise RuntimeError(f"server did not start; see {data_dir}")
        time.sleep(0.5)


def clip_zip(frames: list) -> bytes:  # noqa: ANN001 - synthetic frames
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for i, f in enumerate(frames):
            z.writestr(f"{i:03d}.png", png_bytes(f.image[:, :, ::-1]))
        z.writestr("poses.json", json.dumps([f.pose.tolist() for f in frames]))
    return buf.getvalue()


def measure_config(data_dir: Path, env: dict[str, str], frames: list, image: bytes, args: argparse.Namespace,
                   singles: bool) -> dict:
    """One server: single-request latencies (``singles``), concurrency and stream, idle and adapting."""
    out: dict[str, object] = {}
    proc, url = start_server(data_dir, env)
    try:
        client = GfMClient(url, timeout=300)
        K = frames[0].K
        client.put_camera("bench", intrinsics={"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
                                               "width": args.width, "height": args.height},
                          camera_height=float(frames[0].camera_height),
                          mounting={"normal": [float(v) for v in frames[0].normal]})
        pngs = [png_bytes(f.image[:, :, ::-1]) for f in frames]
        infer_npz = lambda c: c.infer(image, camera_id="bench", npz=True)  # noqa: E731
        server_forward: list[float] = []

        def http_json() -> None:
            server_forward.append(client.infer(image, camera_id="bench").meta.timings.forward_ms)

        if singles:
            out["http_json"] = _stats(_timed(http_json, args.n))
            out["http_json_server_forward"] = _stats(server_forward[-args.n:])
            out["http_npz"] = _stats(_timed(lambda: infer_npz(client), args.n))
        out["concurrency_idle"] = [closed_loop(url, k, args.seconds, infer_npz) for k in CLIENTS]
        out["stream_idle"] = stream_at_rate(url, "bench", pngs, args.seconds, STREAM_FPS)

        clip = client.upload_clip("bench", clip_zip(frames)).clip
        job = client.adapt("bench", [clip.id], steps=10000)
        while client.get_job(job.id).step < 1:
            time.sleep(0.5)
        if singles:
            server_forward.clear()
            out["http_json_during_adaptation"] = _stats(_timed(http_json, args.n, warmup=1))
            out["http_json_during_adaptation_server_forward"] = _stats(server_forward[-args.n:])
        out["concurrency_adapting"] = [closed_loop(url, k, args.seconds, infer_npz) for k in CLIENTS]
        out["stream_adapting"] = stream_at_rate(url, "bench", pngs, args.seconds, STREAM_FPS)
        out["adaptation_steps_per_s"] = client.get_job(job.id).steps_per_s
        client.cancel(job.id)
        client.wait_for(job.id, timeout=300)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    return out


def bare_forward(weights: bytes, args: argparse.Namespace, onnx_path: Path | None) -> dict:
    model = for_inference(load_weights(weights).model)
    x = torch.rand(1, 3, args.height, args.width)
    x_cl = x.contiguous(memory_format=torch.channels_last)

    def torch_forward() -> None:
        with torch.inference_mode():
            model(x_cl, num_scales=1)

    out = {"torch_channels_last": _stats(_timed(torch_forward, args.n))}
    if onnx_path is not None:
        rt = OnnxRuntime(onnx_path, model.config, threads=args.threads)
        out["onnxruntime"] = _stats(_timed(lambda: rt.forward(x), args.n))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=30, help="timed single requests per measurement")
    p.add_argument("--seconds", type=float, default=12.0, help="per concurrency level and per stream run")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--threads", type=int, default=2, help="torch / ONNX Runtime threads of the API")
    p.add_argument("--worker-threads", type=int, default=1)
    p.add_argument("--runtime", choices=("onnx", "torch"), default="onnx")
    p.add_argument("--window-ms", type=float, default=5.0, help="micro-batching window of the batching run")
    p.add_argument("--max-batch", type=int, default=8)
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "service_latency.json")
    args = p.parse_args()

    load_before = os.getloadavg()
    torch.set_num_threads(args.threads)
    frames = render_clip("kitti-like", 10, seed=0, width=args.width, height=args.height)
    image = png_bytes(frames[3].image[:, :, ::-1])
    settings = Settings(data_dir=Path(tempfile.mkdtemp()), model_width=args.width, model_height=args.height)
    weights, provenance = base_weights(settings)
    onnx_dir = Path(tempfile.mkdtemp(prefix="gfm-bench-onnx-"))
    onnx_path = None
    if args.runtime == "onnx":  # the export the service makes on first load, made before it starts
        onnx_path = cached_onnx(load_weights(weights).model, hashlib.sha256(weights).hexdigest(), args.width,
                                args.height, onnx_dir)
    results: dict[str, object] = {"forward": bare_forward(weights, args, onnx_path), "configs": {}}
    env = {"GFM_MODEL_WIDTH": str(args.width), "GFM_MODEL_HEIGHT": str(args.height), "GFM_RUNTIME": args.runtime,
           "GFM_ONNX_DIR": str(onnx_dir), "GFM_API_TORCH_THREADS": str(args.threads),
           "GFM_WORKER_TORCH_THREADS": str(args.worker_threads), "GFM_LOG_LEVEL": "WARNING",
           "GFM_MAX_BATCH": str(args.max_batch), "OMP_NUM_THREADS": str(args.threads)}
    # (name, batching window, intra-op threads of each request): the last layout runs each
    # request's forward on one thread, so concurrent requests fill the cores side by side
    layouts = (("no_batching", 0.0, args.threads), (f"batching_{args.window_ms:g}ms", args.window_ms, args.threads),
               ("one_thread_per_request", 0.0, 1))
    for name, window, threads in layouts:
        data_dir = Path(tempfile.mkdtemp(prefix="gfm-bench-"))
        config_env = {**env, "GFM_BATCH_WINDOW_MS": str(window), "GFM_API_TORCH_THREADS": str(threads),
                      "OMP_NUM_THREADS": str(threads)}
        results["configs"][name] = measure_config(data_dir, config_env, frames, image, args, singles=name == "no_batching")
        print(name, json.dumps(results["configs"][name]["concurrency_idle"]), flush=True)

    results["setup"] = {"model_input": f"{args.width}x{args.height}", "runtime": args.runtime,
                        "api_threads": args.threads, "worker_torch_threads": args.worker_threads,
                        "window_ms": args.window_ms, "max_batch": args.max_batch, "seconds": args.seconds,
                        "cpu_count": os.cpu_count(),
                        "load_average_1_5_15_before": [round(v, 2) for v in load_before],
                        "load_average_1_5_15_after": [round(v, 2) for v in os.getloadavg()],
                        "platform": platform.platform(), "torch": torch.__version__,
                        "model": f"{settings.model_variant} ({'shipped weights' if provenance.trained else 'untrained init'})",
                        "note": "HTTP timings include PNG upload, decode, forward, closed forms, encoding and "
                                "client-side decoding of the maps, over loopback, clients on the same 2 cores"}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
