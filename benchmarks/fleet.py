"""A fleet on one service: many cameras, each with its own adapter version in production.

    python benchmarks/fleet.py [--cameras 1000] [--registered 10000] [--seconds 20] [--repeats 3]

Starts the real server (``python -m gfm_service.server``, embedded defaults: SQLite, local
blobs, the shipped base, the CPU runtime rule) on a free loopback port with a temporary data
directory, and through the HTTP API registers ``--cameras`` cameras, imports one adapter
version per camera (the base with every adapter parameter moved: ``models.adapters.perturbed``;
an adapter's size and serving cost without an adaptation run) and promotes it. Then, all in
that one server, closed-loop clients send ``POST /v1/infer`` (640x192 PNG, .npz response):

- ``one_camera_base``: one camera on the base version (what a fleet without adapters runs,
  on ONNX Runtime, the CPU default; its export is made before the server starts);
- ``one_camera_adapter``: one camera on its adapter version (on the base's adapter graph on
  ONNX Runtime, exported before the server starts as the worker would have: the figure the
  fleet goals compare with);
- ``round_robin``: every request the next of the ``--cameras`` cameras, after one warm pass
  over all of them (each camera's first request loads its adapter: ``first_pass``);
- the same at 4 clients with micro-batching (``GFM_BATCH_WINDOW_MS``) in a second server, so
  one forward mixes cameras;
- ``registered``: ``--registered`` cameras in all, each with an adapter version, requests
  spread over all of them (more adapters than the cache holds: misses are part of the cost).

Each figure is ``--repeats`` runs of ``--seconds`` (mean and spread). Server RSS is read
from /proc after each phase, and the adapters' and the base's bytes on disk. Writes
``benchmarks/results/fleet.json``; ``benchmarks/write_report.py`` renders it.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import platform
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from bench_service_latency import closed_loop, start_server
from benchmarks_common import RESULTS, write_json

from adaptation.synthetic.domains import render_clip
from gfm_service.client import GfMClient
from models.adapter_runtime import SharedBase
from models.adapters import adapter_bytes, extract_adapter, perturbed
from models.checkpoint import load_checkpoint
from models.images import png_bytes
from models.onnx_adapters import export_shared_onnx, shared_onnx_file_name
from models.onnx_runtime import cached_onnx
from models.predict import for_inference
from models.registry import default_weights_path

W, H = 640, 192


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return round(int(line.split()[1]) / 1024.0, 1)
    return float("nan")


def camera_body(frame) -> dict:  # noqa: ANN001 - a rendered synthetic frame
    K = frame.K
    return {"intrinsics": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                           "width": W, "height": H}, "camera_height": float(frame.camera_height)}


def register(url: str, cameras: range, body: dict, base: bytes, threads: int = 6) -> list[int]:
    """Cameras ``fleet<i>``, each with an adapter version imported and promoted; their version ids."""
    model = load_checkpoint(base).model
    digest = hashlib.sha256(base).hexdigest()
    local = threading.local()

    def one(i: int) -> int:
        if not hasattr(local, "c"):
            local.c = GfMClient(url, timeout=300)
        cam = f"fleet{i}"
        local.c.put_camera(cam, body["intrinsics"], body["camera_height"])
        tuned = perturbed(model, i)
        data = adapter_bytes(extract_adapter(tuned), tuned.config, digest, {"note": f"fleet benchmark camera {i}"})
        v = local.c.import_model(data, camera_id=cam)
        local.c.promote(cam, v.id)
        return v.id

    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(one, cameras))


def repeated(fn, repeats: int) -> dict:  # noqa: ANN001
    runs = [fn() for _ in range(repeats)]
    out: dict = {"runs": runs}
    for key in ("requests_per_s", "p50_ms", "p95_ms"):
        values = np.array([r[key] for r in runs], dtype=float)
        out[key] = {"mean": round(float(values.mean()), 2), "min": round(float(values.min()), 2),
                    "max": round(float(values.max()), 2)}
    return out


def infer_loop(url: str, image: bytes, cams: list[str], clients: int, seconds: float) -> dict:
    counter = itertools.count()
    return closed_loop(url, clients, seconds,
                       lambda c: c.infer(image, camera_id=cams[next(counter) % len(cams)], npz=True))


def phase_server(data_dir: Path, env: dict[str, str], args: argparse.Namespace, image: bytes, body: dict,
                 batching: bool) -> dict:
    data_dir.mkdir(parents=True)
    proc, url = start_server(data_dir, env)
    try:
        with GfMClient(url, timeout=300) as c:
            base = c.http.get("/v1/models/1/weights").content
            c.put_camera("solo-base", body["intrinsics"], body["camera_height"])
        out: dict = {"rss_idle_mb": rss_mb(proc.pid)}
        t0 = time.perf_counter()
        ids = register(url, range(args.cameras), body, base)
        out["register_s"] = round(time.perf_counter() - t0, 1)
        cams = [f"fleet{i}" for i in range(args.cameras)]
        clients = 4 if batching else 1
        if not batching:
            out["one_camera_base"] = repeated(lambda: infer_loop(url, image, ["solo-base"], 1, args.seconds), args.repeats)
            out["rss_one_camera_mb"] = rss_mb(proc.pid)
            out["one_camera_adapter"] = repeated(lambda: infer_loop(url, image, cams[:1], 1, args.seconds), args.repeats)
            out["rss_one_adapter_mb"] = rss_mb(proc.pid)
        t0 = time.perf_counter()
        with GfMClient(url, timeout=300) as c:
            for cam in cams:  # each camera's first request loads its adapter
                c.infer(image, camera_id=cam, npz=True)
        out["first_pass"] = {"cameras": len(cams), "seconds": round(time.perf_counter() - t0, 1),
                             "requests_per_s": round(len(cams) / (time.perf_counter() - t0), 2)}
        out["round_robin"] = repeated(lambda: infer_loop(url, image, cams, clients, args.seconds), args.repeats)
        out["rss_round_robin_mb"] = rss_mb(proc.pid)
        out["clients"] = clients
        if batching:
            with GfMClient(url, timeout=300) as c:
                out["metrics"] = [line for line in c.metrics().splitlines() if line.startswith("gfm_model_cache")]
            return out
        if args.registered > args.cameras:
            t0 = time.perf_counter()
            ids += register(url, range(args.cameras, args.registered), body, base)
            out["register_more_s"] = round(time.perf_counter() - t0, 1)
            every = [f"fleet{i}" for i in range(args.registered)]
            rng = np.random.default_rng(0)
            spread = [every[i] for i in rng.permutation(len(every))]
            out["registered"] = {"cameras": args.registered,
                                 **repeated(lambda: infer_loop(url, image, spread, 1, args.seconds), args.repeats)}
            out["rss_registered_mb"] = rss_mb(proc.pid)
        with GfMClient(url, timeout=300) as c:
            out["metrics"] = [line for line in c.metrics().splitlines() if line.startswith("gfm_model_cache")]
            sizes = [c.get_model(v).size for v in ids[:50]]
        out["adapter_bytes"] = {"mean": float(np.mean(sizes)), "max": int(max(sizes))}
        out["base_bytes"] = len(base)
        return out
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cameras", type=int, default=1000)
    p.add_argument("--registered", type=int, default=10000)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="intra-op threads per request (GFM_API_TORCH_THREADS)")
    p.add_argument("--window-ms", type=float, default=5.0, help="micro-batching window of the batched phase")
    p.add_argument("--out", type=Path, default=RESULTS / "fleet.json")
    args = p.parse_args()
    frame = render_clip("kitti-like", 3, seed=0, width=W, height=H)[1]
    image = png_bytes(frame.image)
    body = camera_body(frame)
    env = {"GFM_API_TORCH_THREADS": str(args.threads), "GFM_LOG_LEVEL": "WARNING", "OMP_NUM_THREADS": "2",
           "GFM_MAX_QUEUE_LENGTH": "1"}
    results: dict = {"machine": {"cpus": torch.get_num_threads(), "platform": platform.platform()},
                     "args": {k: str(v) for k, v in vars(args).items()}, "frame": [W, H]}
    with tempfile.TemporaryDirectory(prefix="gfm-fleet-") as tmp:
        # the base's ONNX export, made before the server starts (the service makes it on first
        # load, in the background): the base camera runs on the default CPU runtime throughout
        shipped = default_weights_path().read_bytes()
        base = load_checkpoint(shipped).model
        digest = hashlib.sha256(shipped).hexdigest()
        cached_onnx(base, digest, base.config.width, base.config.height, Path(tmp) / "onnx")
        export_shared_onnx(SharedBase(for_inference(base)), base.config.width, base.config.height,
                           Path(tmp) / "onnx" / shared_onnx_file_name(digest, base.config.width, base.config.height))
        env["GFM_ONNX_DIR"] = str(Path(tmp) / "onnx")
        results["unbatched"] = phase_server(Path(tmp) / "a", env, args, image, body, batching=False)
        write_json(args.out, results)
        results["batched"] = phase_server(Path(tmp) / "b", {**env, "GFM_BATCH_WINDOW_MS": str(args.window_ms)},
                                          argparse.Namespace(**{**vars(args), "registered": 0}), image, body,
                                          batching=True)
    write_json(args.out, results)
    print(json.dumps({k: v for k, v in results["unbatched"].items() if k not in ("metrics",)}, indent=1)[:3000])


if __name__ == "__main__":
    main()
