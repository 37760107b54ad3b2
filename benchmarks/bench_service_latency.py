"""Inference latency of the service over HTTP vs the bare forward pass, idle and while an
adaptation job runs.

Starts the real server (``python -m gfm_service.server``) on a free loopback port with a
temporary data directory, renders a synthetic kitti-like clip at the model size, and
measures p50/p95 of:

- ``forward``: ``GfM.forward`` alone in this process (same thread count as the API);
- ``http_json``: ``POST /v1/infer`` with all four maps as base64 .npy in JSON;
- ``http_npz``: the same with ``format=npz``;
- ``http_json_during_adaptation``: ``http_json`` while a worker process adapts.

Writes ``benchmarks/results/service_latency.json``.

Usage: ``python benchmarks/bench_service_latency.py [--n 30] [--width 640 --height 192]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from adaptation.synthetic.domains import render_clip  # noqa: E402
from gfm_service.client import GfMClient  # noqa: E402
from models.images import png_bytes  # noqa: E402
from gfm_service.services.weights import base_weights, load_weights  # noqa: E402
from gfm_service.settings import Settings  # noqa: E402


def _stats(samples_ms: list[float]) -> dict[str, float]:
    a = np.asarray(samples_ms)
    return {"n": int(a.size), "p50_ms": round(float(np.percentile(a, 50)), 2),
            "p95_ms": round(float(np.percentile(a, 95)), 2), "mean_ms": round(float(a.mean()), 2)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _timed(fn, n: int, warmup: int = 3) -> list[float]:  # noqa: ANN001
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000.0)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=30, help="timed requests per measurement")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--threads", type=int, default=1, help="torch threads of the API (and of the bare pass)")
    p.add_argument("--worker-threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "service_latency.json")
    args = p.parse_args()

    load_before = os.getloadavg()
    frames = render_clip("kitti-like", 10, seed=0, width=args.width, height=args.height)
    K = frames[0].K
    image = png_bytes(frames[3].image[:, :, ::-1])

    data_dir = Path(tempfile.mkdtemp(prefix="gfm-bench-"))
    settings = Settings(data_dir=data_dir, model_width=args.width, model_height=args.height)
    torch.set_num_threads(args.threads)
    weights, provenance = base_weights(settings)
    # the same memory layout the service's model cache uses
    model = load_weights(weights).model.to(memory_format=torch.channels_last)
    x = torch.rand(1, 3, args.height, args.width).contiguous(memory_format=torch.channels_last)

    def forward() -> None:
        with torch.inference_mode():
            model(x)

    results: dict[str, object] = {"forward": _stats(_timed(forward, args.n))}

    port = _free_port()
    env = {**os.environ, "GFM_MODEL_WIDTH": str(args.width), "GFM_MODEL_HEIGHT": str(args.height),
           "GFM_API_TORCH_THREADS": str(args.threads), "GFM_WORKER_TORCH_THREADS": str(args.worker_threads),
           "GFM_LOG_LEVEL": "WARNING", "OMP_NUM_THREADS": str(args.threads)}
    log = open(data_dir / "server.log", "ab")
    proc = subprocess.Popen([sys.executable, "-m", "gfm_service.server", "--data-dir", str(data_dir),
                             "--port", str(port)], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        client = GfMClient(f"http://127.0.0.1:{port}", timeout=120)
        deadline = time.monotonic() + 180
        while True:
            try:
                if client.readyz()["ready"]:
                    break
            except Exception:  # noqa: BLE001 - not up yet
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("server did not start; see " + str(data_dir / "server.log"))
            time.sleep(0.5)
        client.put_camera("bench", intrinsics={"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
                                               "width": args.width, "height": args.height},
                          camera_height=float(frames[0].camera_height),
                          mounting={"normal": [float(v) for v in frames[0].normal]})
        server_forward: list[float] = []

        def http_json() -> None:
            server_forward.append(client.infer(image, camera_id="bench").meta.timings.forward_ms)

        results["http_json"] = _stats(_timed(http_json, args.n))
        results["http_json_server_forward"] = _stats(server_forward[-args.n:])
        results["http_npz"] = _stats(_timed(lambda: client.infer(image, camera_id="bench", npz=True), args.n))

        import io
        import zipfile

        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            for i, f in enumerate(frames):
                z.writestr(f"{i:03d}.png", png_bytes(f.image[:, :, ::-1]))
            z.writestr("poses.json", json.dumps([f.pose.tolist() for f in frames]))
        clip = client.upload_clip("bench", buf.getvalue()).clip
        job = client.adapt("bench", [clip.id], steps=10000)
        while client.get_job(job.id).step < 1:
            time.sleep(0.5)
        server_forward.clear()
        results["http_json_during_adaptation"] = _stats(_timed(http_json, args.n, warmup=1))
        results["http_json_during_adaptation_server_forward"] = _stats(server_forward[-args.n:])
        running = client.get_job(job.id)
        results["adaptation_steps_per_s"] = running.steps_per_s
        client.cancel(job.id)
        client.wait_for(job.id, timeout=300)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)

    results["setup"] = {"model_input": f"{args.width}x{args.height}", "api_torch_threads": args.threads,
                        "worker_torch_threads": args.worker_threads, "cpu_count": os.cpu_count(),
                        "load_average_1_5_15_before": [round(v, 2) for v in load_before],
                        "load_average_1_5_15_after": [round(v, 2) for v in os.getloadavg()],
                        "platform": platform.platform(), "torch": torch.__version__,
                        "model": f"{settings.model_variant} ({'shipped weights' if provenance.get('trained') else 'untrained init'}), channels-last",
                        "note": "HTTP timings include PNG upload, decode, forward, closed forms, encoding and "
                                "client-side decoding of the maps, over loopback"}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
