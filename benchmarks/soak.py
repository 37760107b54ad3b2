"""Soak: the embedded default under mixed load for a while; does the data dir stay flat?

    python benchmarks/soak.py [--minutes 10] [--seed 0]

Starts the real server (``python -m gfm_service.server``: SQLite and local blobs in a temporary
data dir, the shipped base, the local worker) with a short retention policy and sweep, so that
what retention does shows within minutes instead of days (the settings are in the report):
stream buffer 32 frames, the newest 2 unpromoted versions per camera, rejected versions and clips
kept 90 s, blobs 30 s after their last use, a sweep every 15 s. Then, at once and for
``--minutes``:

- two cameras each post a new frame (new bytes every time) every 0.25 s; one of them has online
  adaptation every 48 frames (stream jobs, whose snapshots are clips);
- a 12-frame clip (new bytes) is uploaded with ``adapt=true`` (5 steps) every 45 s, alternating
  cameras: each job leaves a version, accepted or rejected;
- one client runs ``POST /v1/infer`` back to back.

Every 10 s it samples the data dir's bytes on disk (SQLite with its WAL, blobs, ONNX exports;
not the server's log, which this script writes there and a deployment sends to stderr), each
part apart, and ``GET /v1/storage``. Writes ``benchmarks/results/soak.json`` and a plot
``docs/img/soak.png``; "flat" is judged on the second half: the slope of a least-squares line
through its samples, against the bytes the load wrote per minute.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import tempfile
import threading
import time
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
from bench_service_latency import start_server
from benchmarks_common import RESULTS, write_json

from adaptation.synthetic.domains import render_clip
from gfm_service.client import GfMAPIError, GfMClient
from models.images import png_bytes

W, H = 320, 96
RETENTION_S = 90.0
SETTINGS = {
    "GFM_STREAM_BUFFER_SIZE": "32", "GFM_RETAIN_CANDIDATES": "2",
    "GFM_RETAIN_REJECTED_DAYS": str(RETENTION_S / 86400), "GFM_RETAIN_CLIPS_DAYS": str(RETENTION_S / 86400),
    "GFM_BLOB_GRACE_S": "30", "GFM_BLOB_SWEEP_INTERVAL_S": "15", "GFM_MAX_QUEUE_LENGTH": "4",
    "GFM_MAX_CLIP_FRAMES": "64", "GFM_DEFAULT_STEPS": "5", "GFM_GATE_CANARY": "false",
}
PLOT = Path(__file__).resolve().parents[1] / "docs" / "img" / "soak.png"


def dir_bytes(root: Path) -> dict[str, int]:
    """Bytes of the files under ``root`` (what ``du --apparent-size`` counts) by part: ``sqlite``
    (database, WAL, shared memory), ``blobs``, ``onnx``, ``log`` (this script's server log) and
    ``total`` (all but the log)."""
    parts = {"sqlite": 0, "blobs": 0, "onnx": 0, "log": 0, "other": 0}
    for dirpath, _, files in os.walk(root):
        top = Path(dirpath).relative_to(root).parts[:1]
        for name in files:
            part = ("log" if name.startswith("server-") else "sqlite" if name.startswith("gfm.sqlite3")
                    else top[0] if top and top[0] in parts else "other")
            try:
                parts[part] += os.stat(os.path.join(dirpath, name)).st_size
            except FileNotFoundError:  # deleted while walking
                pass
    parts["total"] = sum(v for k, v in parts.items() if k != "log")
    return parts


class Load:
    """The mixed load: threads that run until ``stop`` and count what they did."""

    def __init__(self, url: str, frames: list[np.ndarray], poses: list[list], seed: int) -> None:
        self.url, self.frames, self.poses = url, frames, poses
        self.rng = np.random.default_rng(seed)
        self.stop = threading.Event()
        self.counts: dict[str, int] = {}
        self.errors: dict[str, int] = {}
        self.bytes_posted = 0
        self.lock = threading.Lock()

    def _count(self, what: str, ok: bool, size: int = 0) -> None:
        with self.lock:
            table = self.counts if ok else self.errors
            table[what] = table.get(what, 0) + 1
            self.bytes_posted += size if ok else 0

    def _unique(self, image: np.ndarray) -> np.ndarray:
        """``image`` with one pixel changed at random: new bytes, the same picture."""
        out = image.copy()
        with self.lock:
            y, x = int(self.rng.integers(H)), int(self.rng.integers(W))
            out[y, x] = self.rng.integers(0, 256, 3)
        return out

    def frames_loop(self, camera: str) -> None:
        with GfMClient(self.url, timeout=120) as c:
            i = 0
            while not self.stop.wait(0.25):
                data = png_bytes(self._unique(self.frames[i % len(self.frames)]))
                try:
                    c.post_frame(camera, data, timestamp=i * 0.1)
                    self._count("frames", True, len(data))
                except GfMAPIError as e:
                    self._count(f"frames {e.status} {e.code}", False)
                i += 1

    def clips_loop(self) -> None:
        with GfMClient(self.url, timeout=300) as c:
            n = 0
            while not self.stop.is_set():
                buf = io.BytesIO()
                with zipfile.ZipFile(buf, "w") as z:
                    for i, f in enumerate(self.frames[:12]):
                        z.writestr(f"{i:03d}.png", png_bytes(self._unique(f)))
                    z.writestr("poses.json", json.dumps(self.poses[:12]))
                try:
                    c.upload_clip(("cam-a", "cam-b")[n % 2], buf.getvalue(), adapt=True, steps=5)
                    self._count("clips", True, buf.tell())
                except GfMAPIError as e:  # 429 queue_full when the worker lags: counted, not fatal
                    self._count(f"clips {e.status} {e.code}", False)
                n += 1
                self.stop.wait(45.0)

    def infer_loop(self) -> None:
        with GfMClient(self.url, timeout=120) as c:
            data = png_bytes(self.frames[0])
            while not self.stop.is_set():
                try:
                    c.infer(data, camera_id="cam-a", outputs=["gamma"], npz=True)
                    self._count("infer", True)
                except GfMAPIError as e:
                    self._count(f"infer {e.status} {e.code}", False)


def slope_per_min(t: list[float], y: list[int]) -> float:
    """Least-squares slope of ``y`` against ``t`` (s), in units per minute."""
    return float(np.polyfit(np.asarray(t), np.asarray(y, dtype=np.float64), 1)[0] * 60.0)


def plot(samples: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s["t_s"] / 60 for s in samples]
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    ax.plot(t, [s["data_dir_bytes"] / 1e6 for s in samples], label="data dir on disk")
    for key, label in (("frames", "buffered frames"), ("clips", "clips"), ("versions", "versions")):
        ax.plot(t, [s["storage"][key]["bytes"] / 1e6 for s in samples], label=f"{label} (GET /v1/storage)", lw=1)
    ax.plot(t, [s["posted_bytes"] / 1e6 for s in samples], "--", color="grey", label="bytes posted (cumulative)")
    ax.set_xlabel("minutes")
    ax.set_ylabel("MB")
    ax.set_title("Soak of the embedded default: data dir size under mixed load")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--every-s", type=float, default=10.0, help="sampling interval")
    args = ap.parse_args()

    clip = render_clip("kitti-like", 24, seed=args.seed, width=W, height=H)
    frames = [f.image[:, :, ::-1].copy() for f in clip]  # RGB
    poses = [f.pose.tolist() for f in clip]
    K = clip[0].K
    camera = {"intrinsics": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                             "width": W, "height": H},
              "camera_height": float(clip[0].camera_height), "mounting": {"normal": [float(v) for v in clip[0].normal]}}
    with tempfile.TemporaryDirectory(prefix="gfm-soak-") as tmp:
        data_dir = Path(tmp) / "data"
        data_dir.mkdir()
        proc, url = start_server(data_dir, SETTINGS)
        try:
            with GfMClient(url, timeout=120) as c:
                c.put_camera("cam-a", **camera, online_adaptation_every=48)
                c.put_camera("cam-b", **camera)
                load = Load(url, frames, poses, args.seed)
                threads = [threading.Thread(target=load.frames_loop, args=(cam,)) for cam in ("cam-a", "cam-b")]
                threads += [threading.Thread(target=load.clips_loop), threading.Thread(target=load.infer_loop)]
                start = time.monotonic()
                for th in threads:
                    th.start()
                samples = []
                while (elapsed := time.monotonic() - start) < args.minutes * 60:
                    use = c.storage().model_dump(mode="json")
                    on_disk = dir_bytes(data_dir)
                    samples.append({"t_s": elapsed, "data_dir_bytes": on_disk["total"], "parts": on_disk, "storage": {
                        k: use[k] for k in ("total", "unreferenced", "frames", "clips", "versions")},
                        "posted_bytes": load.bytes_posted, "counts": dict(load.counts)})
                    print(f"{elapsed / 60:5.1f} min  data dir {samples[-1]['data_dir_bytes'] / 1e6:7.1f} MB  "
                          f"posted {load.bytes_posted / 1e6:7.1f} MB  {load.counts}", flush=True)
                    time.sleep(max(0.0, args.every_s - (time.monotonic() - start - elapsed)))
                load.stop.set()
                for th in threads:
                    th.join(timeout=300)
                jobs = [j.model_dump(mode="json") for j in c.list_jobs()]
                versions = c.list_models()
        finally:
            proc.terminate()
            proc.wait(timeout=60)

    half = [s for s in samples if s["t_s"] >= samples[-1]["t_s"] / 2]
    t, size = [s["t_s"] for s in half], [s["data_dir_bytes"] for s in half]
    posted_per_min = slope_per_min([s["t_s"] for s in samples], [s["posted_bytes"] for s in samples])
    out = {
        "minutes": args.minutes, "seed": args.seed, "settings": SETTINGS, "image": f"{W}x{H}",
        "platform": platform.platform(), "cpus": os.cpu_count(),
        "samples": samples,
        "counts": load.counts, "errors": load.errors,
        "jobs": {state: sum(1 for j in jobs if j["state"] == state) for state in {j["state"] for j in jobs}},
        "job_errors": dict(Counter((j["error"] or "")[:90] for j in jobs if j["state"] == "failed")),
        "versions_left": len(versions),
        "second_half": {"data_dir_slope_bytes_per_min": slope_per_min(t, size), "min_bytes": min(size),
                        "max_bytes": max(size), "posted_bytes_per_min": posted_per_min},
    }
    write_json(RESULTS / "soak.json", out)
    plot(samples, PLOT)
    h = out["second_half"]
    print(f"second half: data dir {h['min_bytes'] / 1e6:.1f}-{h['max_bytes'] / 1e6:.1f} MB, slope "
          f"{h['data_dir_slope_bytes_per_min'] / 1e6:+.2f} MB/min against {posted_per_min / 1e6:.2f} MB/min posted")


if __name__ == "__main__":
    main()
