"""Digest of the weights that ``gfm adapt`` and the service produce for one clip and seed.

A refactor that claims "behaviour unchanged" runs this before and after and compares the
JSON: every digest is a sha256 over the tensors (sorted by name, dtype and shape included),
so checkpoint metadata such as timestamps does not enter it. One torch thread, CPU.

    python benchmarks/weights_digest.py --out /tmp/digest.json
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import load as load_safetensors

from gfm_service.schemas.cameras import Intrinsics
from models.camera import PinholeCamera

STEPS = 4
SEED = 0


def tensor_digest(data: bytes) -> str:
    """sha256 over a safetensors file's tensors (name, dtype, shape, bytes), sorted by name."""
    tensors = load_safetensors(data)
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = np.ascontiguousarray(tensors[name])
        h.update(f"{name}|{t.dtype}|{t.shape}|".encode())
        h.update(t.tobytes())
    return h.hexdigest()


def _gfm(*args: str) -> None:
    r = subprocess.run([sys.executable, "-m", "gfm_service.cli", *args, "-q", "--threads", "1"],
                       capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"gfm {args[0]} failed: {r.stderr.strip()}")


def cli_digests(clip: Path, work: Path) -> dict[str, str]:
    out = {}
    for poses in ("given", "estimated"):
        for mode in ("adapter", "full"):
            target = work / f"cli-{poses}-{mode}.safetensors"
            _gfm("adapt", "--clip", str(clip), "--steps", str(STEPS), "--seed", str(SEED), "--poses", poses,
                 "--adapt-mode", mode, "--batch-size", "2", "--lr", "1e-4", "--out", str(target))
            out[f"cli/{poses}/{mode}"] = tensor_digest(target.read_bytes())
    return out


def _clip_zip(clip: Path) -> tuple[bytes, dict]:
    meta = json.loads((clip / "clip.json").read_text())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for f in sorted((clip / "frames").iterdir()):
            z.writestr(f.name, f.read_bytes())
        z.writestr("poses.json", json.dumps(meta["poses"]))
    return buf.getvalue(), meta


def _camera_body(meta: dict) -> dict:
    camera = PinholeCamera.from_matrix(meta["K"], meta["width"], meta["height"], meta["camera_height"])
    return {"intrinsics": Intrinsics.from_camera(camera).model_dump(), "camera_height": meta["camera_height"],
            "mounting": {"normal": meta["normal_ref"]}}


def service_digests(clip: Path, work: Path) -> dict[str, str]:
    from fastapi.testclient import TestClient

    from gfm_service.app import create_app
    from gfm_service.services import jobs as job_states
    from gfm_service.settings import Settings
    from gfm_service.worker.process import run_job

    # One thread as the CLI runs; torch serving, so that no ONNX export runs in a background thread
    # of this process while it trains (the worker process never exports during training; a
    # concurrent export perturbs the training's float results here, measured).
    torch.set_num_threads(1)
    body, meta = _clip_zip(clip)
    out = {}
    for poses in ("given", "estimated"):
        for mode in ("adapter", "full"):
            settings = Settings(data_dir=work / f"svc-{poses}-{mode}", api_torch_threads=1,
                                worker_torch_threads=1, log_json=False, batch_size=2, learning_rate=1e-4,
                                seed_adaptation=SEED, model_width=None, model_height=None, runtime="torch")
            with TestClient(create_app(settings, start_runner=False)) as client:
                r = client.put("/v1/cameras/cam", json=_camera_body(meta))
                assert r.status_code == 201, r.text
                r = client.post("/v1/clips", files={"file": ("c.zip", body)}, data={"camera_id": "cam"})
                assert r.status_code == 201, r.text
                job = client.post("/v1/adaptations", json={
                    "camera_id": "cam", "clip_ids": [r.json()["clip"]["id"]], "steps": STEPS, "poses": poses,
                    "adapt_mode": mode}).json()
                job_id, token = job_states.claim_next(client.app.state.ctx.store.db)
                assert job_id == job["id"], job
                run_job(settings, job_id, token)
                job = client.get(f"/v1/adaptations/{job_id}").json()
                if job["version_id"] is None:
                    out[f"service/{poses}/{mode}"] = f"failed: {job['error']}"
                    continue
                fmt = {"format": "adapter"} if mode == "adapter" else {}
                w = client.get(f"/v1/models/{job['version_id']}/weights", params=fmt)
                assert w.status_code == 200, w.text
                out[f"service/{poses}/{mode}"] = tensor_digest(w.content)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        clip = work / "clip"
        _gfm("synth", "--domain", "kitti-like", "--frames", "20", "--seed", "0", "--out", str(clip))
        digests = {**cli_digests(clip, work), **service_digests(clip, work)}
    args.out.write_text(json.dumps(digests, indent=2, sort_keys=True) + "\n")
    print(json.dumps(digests, indent=2, sort_keys=True))


if __name__ == "__main__":
    main()
