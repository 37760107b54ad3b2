"""The blob sweep on both engines (SQLite + local blobs, PostgreSQL + S3): it deletes exactly
the blobs that nothing has used for the grace period, a write that finds its blob present
re-asserts it, and one replica at a time holds the sweep's lease."""

from __future__ import annotations

import hashlib
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backends import BOTH
from gfm_service.app import create_app
from gfm_service.schemas.models import Provenance
from gfm_service.services.registry import NewVersion
from gfm_service.services.sweep import Sweeper, sweep
from gfm_service.store import BlobNotFound, DataStore, sha256_hex
from gfm_service.store.repositories import StreamRepository
from service_support import make_settings, png, zip_bytes

pytestmark = BOTH

GRACE_S = 100.0


def _exists(store: DataStore, sha: str) -> bool:
    try:
        store.blobs.get(sha)
        return True
    except BlobNotFound:
        return False


def _referenced(store: DataStore) -> set[str]:
    return {r[0] for r in store.db.query("SELECT DISTINCT sha256 FROM blob_refs")}


@pytest.fixture
def client(tmp_path, backend):  # noqa: ANN001, ANN201
    settings = make_settings(tmp_path, backend, stream_buffer_size=3, blob_grace_s=GRACE_S, blob_sweep_interval_s=0)
    with TestClient(create_app(settings, start_runner=False)) as c:
        yield c


def _post(client: TestClient, image: bytes) -> None:  # noqa: ANN001
    r = client.post("/v1/cameras/cam/frames", files={"image": ("f", image)})
    assert r.status_code == 201, r.text


def test_the_sweep_deletes_only_blobs_unused_for_the_grace_period(client, synthetic_clip):
    store = client.app.state.ctx.store
    registry = client.app.state.ctx.registry
    assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
    clip = client.post("/v1/clips", files={"file": ("c", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                       data={"camera_id": "cam"})
    assert clip.status_code == 201, clip.text
    clip_frames = {sha256_hex(png(img)) for img in synthetic_clip.images}
    version = registry.register(b"weights of a promoted version", NewVersion(
        source="import", status="accepted", config={}, provenance=Provenance(), camera_id="cam"))
    registry.promote("cam", version.id)
    # f0 is also a frame of the clip; f1..f5 are new bytes; a buffer of 3 evicts f0, f1, f2
    frames = [png(synthetic_clip.images[0])] + [png(np.flipud(img)) for img in synthetic_clip.images[1:6]]
    digests = [sha256_hex(f) for f in frames]
    for f in frames:
        _post(client, f)
    orphan = store.blobs.put(b"stored before the reference table existed").sha256  # no row knows it

    first = sweep(store, GRACE_S)
    assert (first.adopted, first.deleted) == (1, 0)  # nothing unused for the grace period yet
    time.sleep(0.01)
    boundary = time.time()
    time.sleep(0.01)
    _post(client, png(np.flipud(synthetic_clip.images[6])))  # evicts f3 after the boundary

    second = sweep(store, GRACE_S, now=boundary + GRACE_S)  # the grace period has passed for what went unused before
    assert second.deleted == 3
    assert not _exists(store, digests[1]) and not _exists(store, digests[2]) and not _exists(store, orphan)
    assert _exists(store, digests[3])  # unreferenced for less than the grace period: kept
    assert _exists(store, digests[0])  # evicted from the buffer, but the clip still uses it
    referenced = _referenced(store)
    assert clip_frames | {version.sha256, registry.default_version().sha256} | set(digests[4:]) <= referenced
    assert all(_exists(store, sha) for sha in referenced)
    for frame in client.get("/v1/cameras/cam/frames").json()["data"]:
        r = client.get(f"/v1/cameras/cam/frames/{frame['id']}/image")
        assert r.status_code == 200 and hashlib.sha256(r.content).hexdigest() == frame["sha256"]
    production = client.get("/v1/cameras/cam/production").json()["version"]
    assert registry.verified_weights(production)[1] == b"weights of a promoted version"

    third = sweep(store, GRACE_S, now=time.time() + GRACE_S)
    assert third.deleted == 1 and not _exists(store, digests[3])
    assert all(_exists(store, sha) for sha in _referenced(store))


def test_a_sweep_between_a_writes_bytes_and_its_rows_keeps_the_blob(client, synthetic_clip):
    """The window of the race: a write stores bytes that are already present (a no-op), then a
    sweep runs, then the write's rows commit. The write asserted its blob first, so the sweep
    keeps it; bytes merely put again without that assertion would be deleted."""
    store = client.app.state.ctx.store
    assert client.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
    images = [png(img) for img in synthetic_clip.images[:5]]
    for image in images:
        _post(client, image)  # a buffer of 3: images 0 and 1 evicted, unreferenced
    with store.db.transaction() as conn:  # and that long ago
        conn.execute("UPDATE blobs SET touched = 0")
    store.blobs.put(images[1])  # present: a no-op, which tells the sweep nothing
    asserted = store.put_blobs([images[0]])[0]  # what every write does before its rows
    assert sweep(store, GRACE_S).deleted == 1
    assert not _exists(store, sha256_hex(images[1])) and _exists(store, asserted.sha256)
    with store.db.transaction() as conn:  # the write's rows, after the sweep
        frame_id = StreamRepository(store.db).append(conn, "cam", timestamp=None, pose=None, sha256=asserted.sha256,
                                                     width=128, height=64, created=time.time())
    r = client.get(f"/v1/cameras/cam/frames/{frame_id}/image")
    assert r.status_code == 200 and r.content == images[0]


def test_the_sweep_removes_the_onnx_exports_of_the_weights_it_deletes(client, tmp_path):
    """This replica's exports (``<sha256>-<W>x<H>.onnx``, adapter graphs too) of deleted weights go
    with them; exports of weights still stored, and other files, stay."""
    store, registry = client.app.state.ctx.store, client.app.state.ctx.registry
    doomed = store.put_blobs([b"weights nothing uses"])[0].sha256
    kept = registry.default_version().sha256
    exports = tmp_path / "exports"
    exports.mkdir()
    names = [f"{doomed}-128x64.onnx", f"{doomed}-adapters-128x64.onnx", f"{kept}-128x64.onnx", "notes.txt"]
    for name in names:
        (exports / name).write_bytes(b"x")
    assert sweep(store, grace_s=0.0, now=time.time() + 1.0, exports_dir=exports).deleted == 1
    assert sorted(p.name for p in exports.iterdir()) == sorted(names[2:])


def test_one_replica_at_a_time_holds_the_sweep_lease(tmp_path, backend):
    settings = make_settings(tmp_path, backend, blob_sweep_interval_s=60.0)
    store = DataStore.from_settings(settings)
    a, b = Sweeper(store, settings), Sweeper(store, settings)
    assert a.run_once() is not None
    assert b.run_once() is None and a.run_once() is not None  # a holds it for two intervals and renews it
    a.start()
    a.stop()  # a stopping replica gives the lease up
    assert b.run_once() is not None and a.run_once() is None


def test_posts_and_sweeps_at_once_never_lose_a_listed_frame(tmp_path, backend, synthetic_clip):
    """8 threads post frames into a buffer of 4 while sweeps with a 3 s grace period run back to
    back: first 40 distinct frames in rotation, then only 8 of them until the other 32, unused
    for the grace period, have been deleted meanwhile. Every post and every listed frame stays
    whole, and every referenced blob exists."""
    grace = 3.0
    settings = make_settings(tmp_path, backend, stream_buffer_size=4, blob_grace_s=grace, blob_sweep_interval_s=0)
    variants = (lambda a: a, np.flipud, np.fliplr, lambda a: np.flipud(np.fliplr(a)), lambda a: np.roll(a, 7, axis=1))
    images = [png(np.ascontiguousarray(v(img))) for v in variants for img in synthetic_clip.images]
    assert len(set(images)) == 40
    with TestClient(create_app(settings, start_runner=False)) as c:
        store = c.app.state.ctx.store
        assert c.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        stop, deleted = threading.Event(), []

        def sweeping() -> None:
            while not stop.is_set():
                deleted.append(sweep(store, grace).deleted)

        def post(image: bytes) -> str:
            r = c.post("/v1/cameras/cam/frames", files={"image": ("f", image)})
            return str(r.status_code) if r.status_code == 201 else r.text

        sweeper = threading.Thread(target=sweeping)
        sweeper.start()
        statuses: list[str] = []
        try:
            with ThreadPoolExecutor(8) as pool:
                statuses += pool.map(post, [images[i % 40] for i in range(200)])
                deadline = time.monotonic() + 60
                while sum(deleted) < 32 and time.monotonic() < deadline:  # the other 32 go meanwhile
                    statuses += pool.map(post, [images[i % 8] for i in range(32)])
        finally:
            stop.set()
            sweeper.join()
        assert statuses == ["201"] * len(statuses), {s: statuses.count(s) for s in set(statuses)}
        assert sum(deleted) >= 32  # deleted while the posts ran
        for frame in c.get("/v1/cameras/cam/frames").json()["data"]:
            r = c.get(f"/v1/cameras/cam/frames/{frame['id']}/image")
            assert r.status_code == 200 and hashlib.sha256(r.content).hexdigest() == frame["sha256"]
        assert all(_exists(store, sha) for sha in _referenced(store))
