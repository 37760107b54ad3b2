"""Load and faults on loopback: inference, frames and clips posted concurrently while an
adaptation job runs, a second server starts on the same data dir, the worker is killed
(-9) and then the first server is killed (-9) and restarted.

Bounded: a fixed duration (``--seconds``, default 30) and a fixed client count; every
socket is 127.0.0.1. Prints and writes (``benchmarks/results/load_faults.json``):
requests, 2xx / 4xx / 5xx, connection errors (requests to the server while it was dead),
acknowledged records (frames, clips) and how many of them are missing afterwards, job
states seen, peak RSS of each server process.

    python benchmarks/bench_load_faults.py --seconds 30
"""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from collections import Counter
from pathlib import Path

import cv2
import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from adaptation.synthetic.domains import render_clip  # noqa: E402

W, H = 128, 64
ENV = {"OMP_NUM_THREADS": "1", "GFM_MODEL_WIDTH": str(W), "GFM_MODEL_HEIGHT": str(H), "GFM_API_TORCH_THREADS": "1",
       "GFM_WORKER_TORCH_THREADS": "1", "GFM_BATCH_SIZE": "1", "GFM_JOB_LEASE_S": "3", "GFM_LOG_LEVEL": "WARNING",
       "GFM_STREAM_BUFFER_SIZE": "100000", "GFM_MAX_QUEUE_LENGTH": "4"}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, data_dir: Path, name: str) -> None:
        self.data_dir, self.name = data_dir, name
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = 0
        self.peak_rss_mb = 0.0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> "Server":
        self.port = _port()
        log = open(self.data_dir.parent / f"{self.name}-{self.port}.log", "ab")
        gfm = Path(sys.executable).parent / "gfm"
        cmd = [str(gfm)] if gfm.exists() else [sys.executable, "-c", "import sys; from gfm_service.cli import main; sys.exit(main())"]
        self.proc = subprocess.Popen([*cmd, "serve", "--data-dir", str(self.data_dir), "--port", str(self.port)],
                                     cwd=REPO, env={**os.environ, **ENV}, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode}")
            try:
                if httpx.get(self.url + "/readyz", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.25)
        raise TimeoutError(f"{self.name} did not become ready")

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def sample_rss(self) -> None:
        if not self.alive():
            return
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    self.peak_rss_mb = max(self.peak_rss_mb, int(line.split()[1]) / 1024.0)
        except OSError:
            pass

    def children(self) -> list[int]:
        pids = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == self.proc.pid:
                    pids.append(int(stat.parent.name))
            except (OSError, ValueError, IndexError):
                pass
        return pids

    def kill9(self) -> None:
        if self.alive():
            self.sample_rss()
            self.proc.kill()
            self.proc.wait(timeout=30)

    def stop(self) -> None:
        if self.alive():
            self.sample_rss()
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=60)


def _png(img: np.ndarray) -> bytes:
    return cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))[1].tobytes()


def _zip(images: list[np.ndarray], poses: list) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for i, img in enumerate(images):
            z.writestr(f"{i:04d}.png", _png(img))
        z.writestr("poses.json", json.dumps(poses))
    return buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="load duration (bounded)")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks/results/load_faults.json")
    args = ap.parse_args()
    frames = render_clip("kitti-like", 8, seed=0, width=W, height=H)
    images = [f.image for f in frames]
    poses = [f.pose.tolist() for f in frames]
    K = frames[0].K
    camera = {"intrinsics": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": W, "height": H},
              "camera_height": float(frames[0].camera_height), "mounting": {"normal": [float(v) for v in frames[0].normal]}}
    clip_zip, frame_png = _zip(images, poses), _png(images[0])

    tmp = Path(tempfile.mkdtemp(prefix="gfm-load-faults-"))
    data = tmp / "data"
    a = Server(data, "A").start()
    httpx.put(a.url + "/v1/cameras/cam", json=camera).raise_for_status()
    clip = httpx.post(a.url + "/v1/clips", files={"file": ("c.zip", clip_zip)}, data={"camera_id": "cam"},
                      timeout=60).json()["clip"]["id"]
    job1 = httpx.post(a.url + "/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 5000}).json()["id"]

    servers = {"A": a}
    lock = threading.Lock()
    status: Counter[str] = Counter()
    acked_frames: list[int] = []
    acked_clips: list[int] = [clip]
    conn_errors = 0
    stop = threading.Event()
    events: list[str] = []

    def pick(i: int) -> Server | None:
        live = [s for s in servers.values() if s.alive()]
        return live[i % len(live)] if live else None

    def client(kind: str, idx: int) -> None:
        nonlocal conn_errors
        n = 0
        with httpx.Client(timeout=60) as c:
            while not stop.is_set():
                n += 1
                srv = pick(idx + n)
                if srv is None:
                    time.sleep(0.1)
                    continue
                try:
                    if kind == "infer":
                        r = c.post(srv.url + "/v1/infer", files={"image": ("f", frame_png)}, data={"camera_id": "cam"})
                    elif kind == "frame":
                        r = c.post(srv.url + "/v1/cameras/cam/frames", files={"image": ("f", _png(images[n % 8]))},
                                   data={"timestamp": str(time.time())})
                    else:
                        r = c.post(srv.url + "/v1/clips", files={"file": ("c.zip", clip_zip)}, data={"camera_id": "cam"})
                except httpx.HTTPError:
                    with lock:
                        conn_errors += 1
                    time.sleep(0.05)
                    continue
                with lock:
                    status[f"{r.status_code // 100}xx"] += 1
                    status[str(r.status_code)] += 1
                    if r.status_code == 201 and kind == "frame":
                        acked_frames.append(r.json()["frame"]["id"])
                    elif r.status_code == 201 and kind == "clip":
                        acked_clips.append(r.json()["clip"]["id"])

    threads = [threading.Thread(target=client, args=(k, i)) for i, k in
               enumerate(["infer"] * 4 + ["frame"] * 2 + ["clip"])]
    t0 = time.monotonic()
    for t in threads:
        t.start()

    def at(fraction: float) -> None:
        while time.monotonic() - t0 < fraction * args.seconds:
            for s in servers.values():
                s.sample_rss()
            time.sleep(0.2)

    job_states: dict[str, str] = {}

    def state(job: int) -> str:
        srv = pick(0)
        return httpx.get(f"{srv.url}/v1/adaptations/{job}", timeout=30).json()["state"] if srv else "unknown"

    def wait_state(job: int, leave: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while (st := state(job)) == leave and time.monotonic() < deadline:
            for srv in servers.values():
                srv.sample_rss()
            time.sleep(0.2)
        return st

    wait_state(job1, "queued", 60)
    at(0.1)
    servers["B"] = Server(data, "B").start()
    events.append("B started on the same data dir while A runs job 1")
    time.sleep(2 * float(ENV["GFM_JOB_LEASE_S"]))
    job_states["job1, two leases after B started"] = state(job1)
    a.kill9()
    events.append("killed server A (SIGKILL) during job 1")
    job_states["job1 after A died and its lease expired"] = wait_state(job1, "running", 30)
    at(0.45)
    servers["A-restarted"] = Server(data, "A-restarted").start()
    events.append("restarted A")
    b = servers["B"]
    job2 = httpx.post(b.url + "/v1/adaptations", json={"camera_id": "cam", "clip_ids": [clip], "steps": 5000}).json()["id"]
    wait_state(job2, "queued", 60)
    time.sleep(1.0)
    owner = next((srv for srv in servers.values() if srv.alive() and srv.children()), None)
    if owner is not None:
        for pid in owner.children():
            os.kill(pid, signal.SIGKILL)
        events.append(f"killed {owner.name}'s worker (SIGKILL) during job 2")
    job_states["job2 after its worker was killed"] = wait_state(job2, "running", 30)
    at(1.0)
    stop.set()
    for t in threads:
        t.join(timeout=120)

    # every acknowledged record is still there
    b = servers["B"]
    present = {r["id"] for r in httpx.get(f"{b.url}/v1/cameras/cam/frames", timeout=60).json()["data"]}
    lost_frames = sorted(set(acked_frames) - present)
    lost_clips = [cid for cid in acked_clips if httpx.get(f"{b.url}/v1/clips/{cid}").status_code != 200]
    for s in servers.values():
        s.sample_rss()
    for s in servers.values():
        s.stop()
    requests = sum(v for k, v in status.items() if k.endswith("xx"))
    result = {
        "seconds": args.seconds, "clients": {"infer": 4, "frames": 2, "clips": 1},
        "requests": requests, "2xx": status["2xx"], "4xx": status["4xx"], "5xx": status["5xx"],
        "by_status": {k: v for k, v in sorted(status.items()) if not k.endswith("xx")},
        "connection_errors": conn_errors,
        "acknowledged": {"frames": len(acked_frames), "clips": len(acked_clips)},
        "lost": {"frames": len(lost_frames), "clips": len(lost_clips)},
        "jobs": job_states, "events": events,
        "peak_rss_mb": {name: round(s.peak_rss_mb, 1) for name, s in servers.items()},
    }
    print(json.dumps(result, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
