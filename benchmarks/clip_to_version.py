"""From clip upload to gated version: how long a camera waits for its first adapted model.

    python benchmarks/clip_to_version.py [--frames 40] [--steps 200] [--modes adapter full]

Starts the real server (``python -m gfm_service.server``, embedded defaults: SQLite, local
blobs, the local worker, the shipped base) once per adaptation mode (``GFM_ADAPT_MODE``),
registers a camera with KITTI odometry 04's intrinsics and height, and uploads its first
``--frames`` frames (1242x375 PNG, no poses: the job estimates them) as one clip with
``adapt=true`` and ``--steps`` steps. It polls the job and splits the wait into: the upload;
queued until the first step is reported (the worker's start, clip decoding, pose estimation
and the triplet source); training; and from the last step to the job's final state (the
gate on held-out triplets, serialising and registering the version, an ONNX export for a
full version). Writes ``benchmarks/results/clip_to_version.json``.

KITTI data: Geiger et al., "Vision meets Robotics: The KITTI Dataset", IJRR 2013,
CC BY-NC-SA 3.0; numbers derived from it are under the same licence.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import tempfile
import time
import zipfile
from pathlib import Path

from bench_service_latency import start_server
from benchmarks_common import KITTI, RESULTS, write_json

from adaptation.data.clips import read_clip
from gfm_service.client import GfMClient


def clip_zip(paths: list[Path]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for i, path in enumerate(paths):
            z.writestr(f"{i:06d}.png", path.read_bytes())
    return buf.getvalue()


def run(mode: str, args: argparse.Namespace, body: dict, data: bytes) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix=f"gfm-c2v-{mode}-"))
    env = {"GFM_ADAPT_MODE": mode, "GFM_LOG_LEVEL": "WARNING", "GFM_WORKER_TORCH_THREADS": str(args.threads),
           "OMP_NUM_THREADS": str(args.threads), "GFM_PROGRESS_EVERY_S": "0.2", "GFM_MAX_UPLOAD_BYTES": str(len(data) * 2)}
    proc, url = start_server(tmp, env)
    try:
        with GfMClient(url, timeout=600) as c:
            c.put_camera("kitti04", body["intrinsics"], body["camera_height"], mounting=body["mounting"])
            t0 = time.perf_counter()
            up = c.upload_clip("kitti04", data, adapt=True, steps=args.steps)
            t_up = time.perf_counter()
            assert up.job_id is not None, "the clip started no job"
            first = last = None
            while True:
                job = c.get_job(up.job_id)
                now = time.perf_counter()
                if first is None and job.step > 0:
                    first = now
                if job.step >= job.total and last is None and job.step > 0:
                    last = now
                if job.state.value not in ("queued", "running"):
                    break
                time.sleep(0.1)
            done = time.perf_counter()
            version = c.get_model(job.version_id) if job.version_id else None
        first = first or done
        last = last or done
        return {"adapt_mode": mode, "upload_s": t_up - t0, "to_first_step_s": first - t_up, "training_s": last - first,
                "after_training_s": done - last, "total_s": done - t0, "state": job.state.value,
                "step_s": (last - first) / max(args.steps - 1, 1), "error": job.error,
                "version_bytes": None if version is None else version.size,
                "version_kind": None if version is None else version.kind}
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--modes", nargs="+", default=["adapter", "full"], choices=["adapter", "full"])
    p.add_argument("--threads", type=int, default=2, help="torch threads of the worker")
    p.add_argument("--out", type=Path, default=RESULTS / "clip_to_version.json")
    args = p.parse_args()
    kitti = read_clip(KITTI)
    K = kitti.K
    body = {"intrinsics": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                           "width": kitti.width, "height": kitti.height},
            "camera_height": float(kitti.camera_height),
            "mounting": {"pitch_deg": float(kitti.pitch_deg or 0.0), "roll_deg": float(kitti.roll_deg or 0.0)}}
    data = clip_zip(list(kitti.frame_paths[: args.frames]))
    results = {"setup": f"KITTI odometry 04 frames 0-{args.frames - 1} ({kitti.width}x{kitti.height} PNG, "
                        f"{len(data) / 1e6:.1f} MB zip, no poses), {args.steps} steps, worker on {args.threads} "
                        f"threads, {os.cpu_count()} cores, nothing else running", "runs": []}
    for mode in args.modes:
        results["runs"].append(run(mode, args, body, data))
        print(json.dumps(results["runs"][-1]), flush=True)
        write_json(args.out, results)


if __name__ == "__main__":
    main()
