"""End to end: the real server (uvicorn in a subprocess, free loopback port, temp data dir)
driven through :class:`gfm_service.client.GfMClient`.

The gate is relaxed here (``GFM_GATE_*``): three adaptation steps of an untrained base
model cannot prove an improvement, and the gate's rejections are tested on their own in
test_service_gate.py. Everything else runs as in production, at a 128x64 model input.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service_support import SyntheticClip, check_closed_forms, png, zip_bytes
from gfm_service.client import GfMAPIError, GfMClient

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m gfm_service.server`` on a data dir; start, stop (SIGTERM) or kill -9."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""

    def start(self, timeout: float = 120.0, **settings: str) -> GfMClient:
        """Start; ``settings`` are extra ``GFM_*`` variables (``blob_grace_s="0"``)."""
        port = _free_port()
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "GFM_MODEL_WIDTH": "128",
               "GFM_MODEL_HEIGHT": "64", "GFM_API_TORCH_THREADS": "1", "GFM_WORKER_TORCH_THREADS": "1",
               "GFM_GATE_MARGIN": "-1", "GFM_GATE_MAX_NORMAL_DEG": "180", "GFM_GATE_HEIGHT_TOLERANCE": "1000",
               "GFM_PROGRESS_EVERY_S": "0.1", "GFM_BATCH_SIZE": "1", "GFM_JOB_LEASE_S": "2",
               **{f"GFM_{k.upper()}": v for k, v in settings.items()}}
        log = open(self.data_dir / f"server-{port}.log", "ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gfm_service.server", "--data-dir", str(self.data_dir), "--port", str(port)],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
        )
        self.url = f"http://127.0.0.1:{port}"
        client = GfMClient(self.url, timeout=60.0)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, (self.data_dir / f"server-{port}.log").read_text()[-3000:]
            try:
                if client.readyz()["ready"]:
                    return client
            except Exception:  # noqa: BLE001 - not listening yet
                time.sleep(0.3)
        raise TimeoutError("server did not become ready")

    def stop(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=60)

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.kill()  # SIGKILL: no shutdown hook runs
        self.proc.wait(timeout=30)


@pytest.fixture()
def server(tmp_path):
    srv = Server(tmp_path)
    yield srv
    if srv.proc is not None and srv.proc.poll() is None:
        srv.proc.kill()
        srv.proc.wait()


def _infer(client: GfMClient, clip: SyntheticClip, version_expected: int) -> None:
    out = client.infer(png(clip.images[3]), camera_id="cam")
    assert out.meta.model_version == version_expected
    check_closed_forms(out.meta.model_dump(), out.maps)


def test_the_client_lists_and_deletes_clips_and_versions_and_sweeps_what_is_left(server: Server,
                                                                                 synthetic_clip: SyntheticClip):
    client = server.start(blob_grace_s="0", blob_sweep_interval_s="0")
    client.put_camera("cam", **synthetic_clip.camera_body())
    logo = [[[0.9, 0.0], [1.0, 0.0], [1.0, 0.1], [0.9, 0.1]]]  # the camera record carries its static mask
    client.put_camera("other", **synthetic_clip.camera_body(), static_mask=logo)
    assert client.get_camera("other").static_mask == logo and client.get_camera("cam").static_mask is None
    used = client.upload_clip("cam", zip_bytes(synthetic_clip.images, synthetic_clip.poses)).clip
    spare = client.upload_clip("other", zip_bytes(synthetic_clip.images[::-1], synthetic_clip.poses[::-1])).clip
    assert {c.id for c in client.list_clips()} == {used.id, spare.id}
    assert [c.id for c in client.list_clips("other")] == [spare.id]
    before = client.storage()
    # content-addressed: the two clips share their frames' blobs
    assert before.clips.rows == 2 and before.clips.blobs == len(synthetic_clip.images)

    job = client.wait_for(client.adapt("cam", [used.id], steps=1).id, timeout=300)
    assert job.state.value == "succeeded", job
    with pytest.raises(GfMAPIError) as err:
        client.delete_clip(used.id)  # the accepted version was adapted on it
    assert (err.value.status, err.value.code) == (409, "clip_in_use")
    with pytest.raises(GfMAPIError) as err:
        client.delete_model(1)  # the base: every camera without a pointer serves it
    assert (err.value.status, err.value.code) == (409, "version_in_use")

    client.delete_model(job.version_id)
    with pytest.raises(GfMAPIError) as err:
        client.get_model(job.version_id)
    assert err.value.status == 404
    client.delete_clip(used.id)  # nothing needs it now
    client.delete_clip(spare.id)
    assert client.list_clips() == []
    with pytest.raises(GfMAPIError) as err:
        client.delete_clip(spare.id)
    assert (err.value.status, err.value.code) == (404, "clip_not_found")

    swept = client.sweep()
    assert swept.blobs_deleted >= len(synthetic_clip.images) + 1  # the frames and the adapter, no grace period
    after = client.storage()
    assert after.clips.rows == 0 and after.clips.blobs == 0 and after.unreferenced.blobs == 0
    assert after.total.bytes < before.total.bytes
    assert client.sweep().blobs_deleted == 0  # nothing left to delete


def test_full_flow_restart_and_kill9(server: Server, synthetic_clip: SyntheticClip, tmp_path: Path):
    client = server.start()
    ready = client.readyz()
    # the shipped base weights serve by default, and readyz says they are trained
    assert ready["default_model_trained"] is True and ready["note"] is None

    # camera, inference
    client.put_camera("cam", **synthetic_clip.camera_body())
    _infer(client, synthetic_clip, version_expected=1)

    # clip upload, adaptation with progress events
    clip = client.upload_clip("cam", zip_bytes(synthetic_clip.images, synthetic_clip.poses)).clip
    assert clip.n_frames == 8 and clip.has_poses
    job = client.adapt("cam", [clip.id], steps=3)
    events = list(client.events(job.id, timeout=300))
    assert events[-1].state.value == "succeeded", events[-1]
    assert any(e.state.value == "running" and e.step >= 1 and e.terms for e in events)
    job = client.wait_for(job.id, timeout=30)
    assert job.step == 3 and job.gate is not None and job.gate.passed

    # the new version, downloaded with a matching sha256
    v = client.get_model(job.version_id)
    assert (v.parent_id, v.camera_id, v.clip_ids, v.status, v.source) == (1, "cam", [clip.id], "accepted", "adaptation")
    assert v.gate is not None and v.gate.metrics["heldout_triplets"] >= 1
    assert v.kind == "adapter" and v.base_id == 1  # the default adaptation mode
    digest = client.download_weights(v.id, tmp_path / "v.adapter.safetensors", format="adapter")
    assert digest == v.sha256 and (tmp_path / "v.adapter.safetensors").stat().st_size == v.size
    merged = client.download_weights(v.id, tmp_path / "v.safetensors")  # a standalone checkpoint
    assert merged == client.get_model(v.id).merged_sha256  # recorded when the service first built it

    # promote, infer on it, roll back, promote again
    assert client.promote("cam", v.id).version == v.id
    _infer(client, synthetic_clip, version_expected=v.id)
    assert client.rollback("cam").version == 1
    _infer(client, synthetic_clip, version_expected=1)
    client.promote("cam", v.id)

    # graceful restart: everything is still there
    server.stop()
    client = server.start()
    assert client.get_camera("cam").production_version == v.id
    assert client.get_clip(clip.id).sha256 == clip.sha256
    assert client.get_model(v.id).sha256 == v.sha256
    assert client.get_job(job.id).state.value == "succeeded"
    _infer(client, synthetic_clip, version_expected=v.id)
    n_versions = len(client.list_models())

    # kill -9 in the middle of a job
    long_job = client.adapt("cam", [clip.id], steps=500)
    deadline = time.monotonic() + 180
    while client.get_job(long_job.id).step < 1:
        assert time.monotonic() < deadline, "job never started stepping"
        time.sleep(0.2)
    server.kill9()
    client = server.start()
    deadline = time.monotonic() + 30  # the dead server's lease (2 s here) must expire first
    while (lost := client.get_job(long_job.id)).state.value == "running":
        assert time.monotonic() < deadline, "the killed server's job was never recovered"
        time.sleep(0.2)
    assert lost.state.value == "interrupted", lost
    assert len(client.list_models()) == n_versions
    assert client.get_camera("cam").production_version == v.id
    _infer(client, synthetic_clip, version_expected=v.id)

    # ... and it can be re-run
    rerun = client.rerun(long_job.id)
    assert rerun.retry_of == long_job.id and rerun.spec == lost.spec
    deadline = time.monotonic() + 180
    while client.get_job(rerun.id).step < 1:
        assert time.monotonic() < deadline, "re-run never started stepping"
        time.sleep(0.2)
    client.cancel(rerun.id)
    assert client.wait_for(rerun.id, timeout=120).state.value == "cancelled"
    with pytest.raises(GfMAPIError) as err:
        client.get_job(10_000)
    assert err.value.status == 404 and err.value.code == "job_not_found"
    metrics = client.metrics()
    assert 'gfm_jobs{state="cancelled"} 1.0' in metrics and 'gfm_jobs{state="interrupted"} 1.0' in metrics
    server.stop()
