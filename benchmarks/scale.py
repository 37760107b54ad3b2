"""Scale-out benchmark (issue 11): adaptation jobs per hour through the Ray runner with 1 and
with 2 worker slots, and inference requests per second through 1 and 2 API replicas, all on
PostgreSQL + an S3-compatible bucket (moto) + a local Ray head, started here on loopback.

    python benchmarks/scale.py [--jobs 4 --steps 40 --requests 60] -> benchmarks/results/scale.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
import tempfile

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout, as the other benchmarks do
sys.path.append(str(ROOT / "tests"))  # after the packages: tests/adaptation is a test dir

from engines import S3_ENV, MotoServer, PostgresServer, RayHead  # noqa: E402
from live_server import LiveServer  # noqa: E402
from service_support import png, zip_bytes  # noqa: E402
from adaptation.synthetic.domains import render_clip  # noqa: E402

RELAXED = {"GFM_GATE_PLANE_NORMAL_TOLERANCE_DEG": "90", "GFM_GATE_MAX_ROAD_GAMMA_GRADIENT": "1000000",
           "GFM_GATE_CANARY": "false"}


def _camera(frames) -> dict:  # noqa: ANN001
    K = frames[0].K
    return {"intrinsics": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": 128, "height": 64},
            "camera_height": float(frames[0].camera_height), "mounting": {"normal": [float(v) for v in frames[0].normal]}}


def jobs_per_hour(env: dict[str, str], slots: int, n_jobs: int, steps: int, frames, work: Path) -> dict:  # noqa: ANN001
    server = LiveServer(work / f"jobs-{slots}", {**env, "GFM_RAY_MAX_JOBS": str(slots)}).start()
    try:
        clip = zip_bytes([f.image for f in frames], [f.pose.tolist() for f in frames])
        ids = []
        for i in range(n_jobs):
            cam = f"s{slots}c{i}"
            httpx.put(f"{server.url}/v1/cameras/{cam}", json=_camera(frames), timeout=60).raise_for_status()
            cid = httpx.post(f"{server.url}/v1/clips", files={"file": ("c.zip", clip)}, data={"camera_id": cam},
                             timeout=120).json()["clip"]["id"]
            ids.append((cam, cid))
        t0 = time.monotonic()
        jobs = [httpx.post(f"{server.url}/v1/adaptations", json={"camera_id": cam, "clip_ids": [cid], "steps": steps},
                           timeout=60).json()["id"] for cam, cid in ids]
        while True:
            states = [httpx.get(f"{server.url}/v1/adaptations/{j}", timeout=30).json() for j in jobs]
            if all(s["state"] not in ("queued", "running") for s in states):
                break
            time.sleep(0.5)
        wall = time.monotonic() - t0
        return {"slots": slots, "jobs": n_jobs, "steps": steps, "wall_s": round(wall, 1),
                "jobs_per_hour": round(3600 * n_jobs / wall, 1), "states": [s["state"] for s in states],
                "steps_per_s_per_job": [round(s["steps_per_s"] or 0, 3) for s in states]}
    finally:
        server.stop()


def infer_rps(env: dict[str, str], replicas: int, n_requests: int, frames, work: Path) -> dict:  # noqa: ANN001
    servers = [LiveServer(work / f"infer-{replicas}-{i}", {**env, "GFM_RUNNER": "local"}).start()
               for i in range(replicas)]
    try:
        httpx.put(f"{servers[0].url}/v1/cameras/bench", json=_camera(frames), timeout=60)
        image = png(frames[0].image)

        def one(i: int) -> int:
            url = servers[i % replicas].url
            return httpx.post(f"{url}/v1/infer", files={"image": ("f.png", image)},
                              data={"camera_id": "bench", "outputs": "gamma"}, timeout=120).status_code

        for i in range(2 * replicas):  # warm-up: each replica's model loaded
            one(i)
        t0 = time.monotonic()
        with ThreadPoolExecutor(4) as pool:
            codes = list(pool.map(one, range(n_requests)))
        wall = time.monotonic() - t0
        return {"replicas": replicas, "requests": n_requests, "concurrency": 4, "wall_s": round(wall, 2),
                "requests_per_s": round(n_requests / wall, 2), "ok": codes.count(200)}
    finally:
        for s in servers:
            s.stop()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=4)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--requests", type=int, default=60)
    args = ap.parse_args()
    import os

    os.environ.update(S3_ENV)
    frames = render_clip("kitti-like", 8, seed=0, width=128, height=64)
    pg, s3, ray = PostgresServer().start(), MotoServer().start(), RayHead(num_cpus=2).start()
    work = Path(tempfile.mkdtemp(prefix="gfm-scale-bench-"))
    try:
        env = {"GFM_DATABASE_URL": pg.create_database(), "GFM_BLOB_URL": s3.blob_url(),
               "GFM_S3_ENDPOINT_URL": s3.endpoint, "GFM_S3_REGION": "us-east-1", "GFM_RUNNER": "ray",
               "GFM_RAY_ADDRESS": ray.address, "GFM_MAX_QUEUE_LENGTH": "32", "GFM_LOG_LEVEL": "WARNING", **RELAXED}
        out = {"machine": f"{os.cpu_count()} CPU cores, no GPU", "model_input": "128x64", "batch_size": 1,
               "jobs": [jobs_per_hour(env, s, args.jobs, args.steps, frames, work) for s in (1, 2)],
               "inference": [infer_rps(env, r, args.requests, frames, work) for r in (1, 2)]}
        out["jobs_ratio_2_over_1"] = round(out["jobs"][1]["jobs_per_hour"] / out["jobs"][0]["jobs_per_hour"], 2)
        out["infer_ratio_2_over_1"] = round(out["inference"][1]["requests_per_s"] / out["inference"][0]["requests_per_s"], 2)
    finally:
        ray.stop(), s3.stop(), pg.stop()
    path = ROOT / "benchmarks" / "results" / "scale.json"
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
