"""Hostile input, in process (TestClient): numbers out of range, bombs, damaged blobs,
version pinning, eviction races, a full disk. Every body is generated here, none committed.

The same middleware, routers and services run as under uvicorn; what needs a real server
(chunked bodies, keep-alive after a 500, liveness under load, two servers) is in
test_service_live.py.
"""

from __future__ import annotations

import gzip
import io
import json
import os
import resource
import struct
import subprocess
import tarfile
import tempfile
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.services.registry import NewVersion
from gfm_service.schemas.models import Provenance
from gfm_service.services.weights import checkpoint_to_bytes, load_weights, provenance_of
from engines import client_module
from service_support import H, W, assert_error, make_settings, png, zip_bytes

BIG = 2**64 + 1


def _rss_peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """Generous pixel limits (4096^2 per image), so only the header-first checks stop bombs."""
    settings = make_settings(tmp_path_factory.mktemp("hostile"), max_upload_bytes=8_000_000,
                             max_image_pixels=4096 * 4096, max_clip_frames=16, max_queue_length=4,
                             max_json_bytes=64 * 1024)
    with TestClient(create_app(settings, start_runner=False)) as c:
        yield c


@pytest.fixture(scope="module")
def cam(client, synthetic_clip) -> str:
    assert client.put("/v1/cameras/hcam", json=synthetic_clip.camera_body()).status_code == 201
    return "hcam"


def _infer(client, image: bytes, **data):  # noqa: ANN001, ANN202
    return client.post("/v1/infer", files={"image": ("f", image)}, data={k: str(v) for k, v in data.items()})


# --- numbers -----------------------------------------------------------------------------
@pytest.mark.parametrize("method,url", [
    ("GET", f"/v1/adaptations/{BIG}"), ("GET", f"/v1/adaptations/{BIG}/events"), ("POST", f"/v1/adaptations/{BIG}/cancel"),
    ("POST", f"/v1/adaptations/{BIG}/retry"), ("GET", f"/v1/clips/{BIG}"), ("GET", f"/v1/models/{BIG}"),
    ("GET", f"/v1/models/{BIG}/weights"), ("POST", "/v1/adaptations/0/retry"), ("GET", "/v1/models/0"),
])
def test_ids_out_of_range_are_422(client, method, url):
    assert_error(client.request(method, url), 422, "validation_error")


def test_body_and_form_integers_out_of_range_are_422(client, cam, synthetic_clip):
    for body in ({"camera_id": cam, "clip_ids": [BIG]}, {"camera_id": cam, "clip_ids": [1], "base_version": BIG},
                 {"camera_id": cam, "clip_ids": [1], "steps": BIG}, {"retry_of": BIG}):
        err = assert_error(client.post("/v1/adaptations", json=body), 422, "validation_error")
        assert any(k in err["message"] for k in ("clip_ids", "base_version", "steps", "retry_of")), err
    assert_error(client.put(f"/v1/cameras/{cam}/production", json={"version": BIG}), 422, "validation_error")
    err = assert_error(_infer(client, png(synthetic_clip.images[0]), camera_id=cam, version=BIG), 422)
    assert "version" in err["message"]
    r = client.post("/v1/models", files={"weights": ("w", b"x")}, data={"parent_id": str(BIG)})
    assert "parent_id" in assert_error(r, 422)["message"]
    r = client.post("/v1/clips", files={"file": ("c", b"x")}, data={"camera_id": cam, "steps": str(BIG)})
    assert "steps" in assert_error(r, 422)["message"]


@pytest.mark.parametrize("patch,field", [
    ({"intrinsics": {"fx": 1e300}}, "fx"), ({"intrinsics": {"cx": 1e300}}, "cx"), ({"intrinsics": {"cy": -5000.0}}, "cy"),
    ({"camera_height": 1e-300}, "camera_height"), ({"camera_height": 1e308}, "camera_height"),
    ({"gamma_min": -1e308, "gamma_max": 1.0}, "gamma_min"), ({"mounting": {"normal": [0, -1e300, 0]}}, "normal"),
    ({"online_adaptation_every": BIG}, "online_adaptation_every"),
])
def test_camera_numbers_outside_physical_ranges_are_422(client, synthetic_clip, patch, field):
    body = synthetic_clip.camera_body()
    for k, v in patch.items():
        body[k] = {**body[k], **v} if isinstance(v, dict) else v
    err = assert_error(client.put("/v1/cameras/bounds", json=body), 422, "validation_error")
    assert field in err["message"], err


@pytest.mark.parametrize("data,code", [
    ({"fx": "1e300"}, "invalid_intrinsics"), ({"camera_height": "1e-300"}, "invalid_camera_height"),
    ({"fx": "1e-300"}, "invalid_intrinsics"), ({"fy": "1e-45"}, "invalid_intrinsics"),
    ({"cx": "1e-320"}, "invalid_intrinsics"),
    ({"camera_height": "1e308"}, "invalid_camera_height"), ({"width": str(BIG)}, "validation_error"),
])
def test_inline_infer_numbers_out_of_range_are_422(client, synthetic_clip, data, code):
    K = synthetic_clip.K
    form = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": W, "height": H, "camera_height": 1.5}
    err = assert_error(_infer(client, png(synthetic_clip.images[0]), **{**form, **data}), 422, code)
    assert next(iter(data)) in err["message"], err  # the field is named


@pytest.mark.parametrize("patch,field", [
    ({"intrinsics": {"fx": 1e-300}}, "fx"), ({"intrinsics": {"cy": 1e-320}}, "cy"),
    ({"mounting": {"pitch_deg": 1e-310}}, "pitch_deg"), ({"mounting": {"normal": [1e-40, -1.0, 0.0]}}, "normal"),
    ({"gamma_min": -1e-39, "gamma_max": 1.0}, "gamma_min"),
])
def test_camera_numbers_that_do_not_survive_float32_are_422(client, synthetic_clip, patch, field):
    body = synthetic_clip.camera_body()
    for k, v in patch.items():
        body[k] = {**body[k], **v} if k == "intrinsics" else v  # a mounting is replaced whole
    err = assert_error(client.put("/v1/cameras/f32", json=body), 422, "validation_error")
    assert field in err["message"] and "float32" in err["message"], err


def test_float32_check_covers_learning_rate_and_timestamps(client, cam, synthetic_clip):
    err = assert_error(client.post("/v1/adaptations", json={"camera_id": cam, "clip_ids": [1], "learning_rate": 1e-300}),
                       422, "validation_error")
    assert "learning_rate" in err["message"] and "float32" in err["message"]
    r = client.post(f"/v1/cameras/{cam}/frames", files={"image": ("f", png(synthetic_clip.images[0]))},
                    data={"timestamp": "1e-320"})
    assert "timestamp" in assert_error(r, 422)["message"]


def test_learning_rate_and_time_budget_bounded(client, cam):
    for extra, field in (({"learning_rate": 1e308}, "learning_rate"), ({"time_budget_s": 1e308}, "time_budget_s")):
        err = assert_error(client.post("/v1/adaptations", json={"camera_id": cam, "clip_ids": [1], **extra}), 422)
        assert field in err["message"]


def test_a_camera_stored_out_of_range_is_409_not_500(client, synthetic_clip):
    assert client.put("/v1/cameras/legacy", json=synthetic_clip.camera_body()).status_code == 201
    db = client.app.state.ctx.store.db
    spec = json.loads(db.query_one("SELECT spec FROM cameras WHERE id = 'legacy'")["spec"])
    spec["camera_height"] = 1e308  # what an older server accepted
    with db.transaction() as conn:
        conn.execute("UPDATE cameras SET spec = ? WHERE id = 'legacy'", (json.dumps(spec),))
    assert_error(_infer(client, png(synthetic_clip.images[0]), camera_id="legacy"), 409, "camera_invalid")
    assert_error(client.get("/v1/cameras/legacy"), 409, "camera_invalid")


def test_a_camera_stored_with_a_focal_length_float32_cannot_hold_is_409_on_inference(client, synthetic_clip):
    """``fx: 1e-320`` is > 0 and was accepted before the float32 check: written through the
    repository as such a server wrote it, it answers 409 on every use, never 500."""
    from gfm_service.store.repositories import CameraRepository

    body = synthetic_clip.camera_body()
    body["intrinsics"]["fx"] = 1e-320
    db = client.app.state.ctx.store.db
    with db.transaction() as conn:
        CameraRepository(db).put(conn, "tiny-fx", body, time.time())
    err = assert_error(_infer(client, png(synthetic_clip.images[0]), camera_id="tiny-fx"), 409, "camera_invalid")
    assert "fx" in err["message"] and "float32" in err["message"], err
    r = client.post("/v1/cameras/tiny-fx/frames", files={"image": ("f", png(synthetic_clip.images[0]))})
    assert_error(r, 409, "camera_invalid")
    assert client.put("/v1/cameras/tiny-fx", json=synthetic_clip.camera_body()).status_code == 200  # PUT again: usable
    assert _infer(client, png(synthetic_clip.images[0]), camera_id="tiny-fx").status_code == 200


def test_camera_id_with_a_trailing_newline_is_refused(client, synthetic_clip):
    assert_error(client.put("/v1/cameras/cam%0A", json=synthetic_clip.camera_body()), 422, "invalid_camera_id")


def test_deeply_nested_json_is_4xx(client, cam, synthetic_clip):
    deep = "[" * 100_000 + "]" * 100_000
    r = client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(synthetic_clip.images))},
                    data={"camera_id": cam, "poses": deep})
    assert_error(r, 422, "invalid_poses")
    r = client.post(f"/v1/cameras/{cam}/frames", files={"image": ("f", png(synthetic_clip.images[0]))},
                    data={"pose": "[" * 2000 + "]" * 2000})
    assert_error(r, 422)
    r = client.put("/v1/cameras/deep", content=b'{"camera_height": ' + b"[" * 30_000 + b"]" * 30_000 + b"}",
                   headers={"Content-Type": "application/json"})
    assert 400 <= r.status_code < 500, r.text


def test_json_body_over_its_route_limit_is_413(client):
    r = client.put("/v1/cameras/huge", content=b'{"x": "' + b"x" * 100_000 + b'"}',
                   headers={"Content-Type": "application/json"})
    assert_error(r, 413, "body_too_large")


# --- decompression bombs -------------------------------------------------------------------
def _jpeg_declaring(width: int, height: int) -> bytes:
    """A tiny real JPEG whose SOF0 header is patched to declare ``width`` x ``height``."""
    ok, buf = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    data = bytearray(buf.tobytes())
    i = data.index(b"\xff\xc0")
    struct.pack_into(">HH", data, i + 5, height, width)
    return bytes(data)


def test_jpeg_bomb_refused_from_its_header(client, cam):
    bomb = _jpeg_declaring(20000, 20000)
    assert len(bomb) < 2000
    before = _rss_peak_mb()
    assert_error(_infer(client, bomb, camera_id=cam), 422, "image_too_large")
    r = client.post(f"/v1/cameras/{cam}/frames", files={"image": ("f", bomb)})
    assert_error(r, 422, "image_too_large")
    assert _rss_peak_mb() - before < 300, "the 20000x20000 JPEG was decoded"


def test_clip_of_big_pngs_refused_before_decoding(client, cam):
    black = png(np.zeros((4096, 4096, 3), np.uint8))  # within the per-image limit, not the camera's size
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for i in range(12):
            z.writestr(f"{i:03d}.png", black)
    before = _rss_peak_mb()
    r = client.post("/v1/clips", files={"file": ("c.zip", buf.getvalue())}, data={"camera_id": cam})
    assert_error(r, 422, "intrinsics_size_mismatch")
    assert _rss_peak_mb() - before < 300, "the frames were decoded before their sizes were checked"


def test_clip_total_pixel_budget(tmp_path, synthetic_clip):
    settings = make_settings(tmp_path, max_clip_pixels=5 * W * H)
    with TestClient(create_app(settings, start_runner=False)) as c:
        c.put("/v1/cameras/c", json=synthetic_clip.camera_body())
        r = c.post("/v1/clips", files={"file": ("c.zip", zip_bytes(synthetic_clip.images))}, data={"camera_id": "c"})
        assert_error(r, 413, "clip_too_large")


def _tar_gz_bomb(gigabytes: int) -> bytes:
    """A gzip stream (many members, as gzip allows) of a tar whose one entry is
    ``gigabytes`` GiB of zeros: about 1 KiB on the wire per MiB unpacked."""
    info = tarfile.TarInfo("0000.png")
    info.size = gigabytes << 30
    mib = b"\0" * (1 << 20)
    one = gzip.compress(mib, compresslevel=9)
    return gzip.compress(info.tobuf(format=tarfile.USTAR_FORMAT), compresslevel=9) + one * (gigabytes << 10)


def test_tar_gz_bomb_stops_at_the_running_total(client, cam):
    bomb = _tar_gz_bomb(4)
    assert len(bomb) < 8_000_000
    start = time.perf_counter()
    r = client.post("/v1/clips", files={"file": ("c.tar.gz", bomb)}, data={"camera_id": cam})
    elapsed = time.perf_counter() - start
    assert_error(r, 413, "archive_too_large")
    assert elapsed < 3.0, f"{elapsed:.1f} s: the archive was unpacked past its limit"


def test_streamed_tar_still_reads_a_good_clip(client, cam, synthetic_clip):
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as t:
        for i, img in enumerate(synthetic_clip.images):
            data = png(img)
            info = tarfile.TarInfo(f"{i}.png")
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
    r = client.post("/v1/clips", files={"file": ("c.tgz", buf.getvalue())}, data={"camera_id": cam})
    assert r.status_code == 201, r.text
    assert r.json()["clip"]["n_frames"] == len(synthetic_clip.images)


# --- integrity -----------------------------------------------------------------------------
def _import_copy(client, note: str, camera_id: str | None = None) -> dict:  # noqa: ANN001
    base_path = client.app.state.ctx.store.blobs.path(client.app.state.ctx.registry.default_version().sha256)
    loaded = load_weights(base_path)
    data = checkpoint_to_bytes(loaded.model, provenance_of(loaded.provenance, note=note))
    form = {"note": note} if camera_id is None else {"note": note, "camera_id": camera_id}
    r = client.post("/v1/models", files={"weights": ("w.safetensors", data)}, data=form)
    assert r.status_code == 201, r.text
    return r.json()


def test_damaged_blob_is_never_served(client, cam, synthetic_clip):
    v = _import_copy(client, "to-damage")
    path = client.app.state.ctx.store.blobs.path(v["sha256"])
    raw = bytearray(path.read_bytes())
    raw[-1000:-600] = os.urandom(400)  # 400 overwritten bytes, same size
    path.write_bytes(bytes(raw))
    err = assert_error(client.get(f"/v1/models/{v['id']}/weights"), 503, "weights_corrupt")
    assert "/" not in err["message"].replace("sha256", "")
    assert_error(_infer(client, png(synthetic_clip.images[0]), camera_id=cam, version=v["id"]), 503, "weights_corrupt")
    metrics = client.get("/metrics").text
    assert 'gfm_weights_integrity_failures{reason="corrupt"}' in metrics
    # restoring the blob (re-importing the same file) puts the version back in service
    path.unlink()
    assert_error(client.get(f"/v1/models/{v['id']}/weights"), 503, "weights_missing")


def test_deleted_blob_is_503_without_a_path(client, cam, synthetic_clip):
    v = _import_copy(client, "to-delete")
    client.app.state.ctx.store.blobs.path(v["sha256"]).unlink()
    for r in (client.get(f"/v1/models/{v['id']}/weights"),
              _infer(client, png(synthetic_clip.images[0]), camera_id=cam, version=v["id"])):
        err = assert_error(r, 503, "weights_missing")
        assert str(client.app.state.ctx.settings.data_dir) not in err["message"]


def test_deleted_or_damaged_base_blob_is_restored_at_start(tmp_path, synthetic_clip):
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings, start_runner=False)) as c:
        base = c.app.state.ctx.registry.default_version()
        path = c.app.state.ctx.store.blobs.path(base.sha256)
    path.unlink()
    with TestClient(create_app(settings, start_runner=False)) as c:
        assert c.get("/readyz").json()["ready"]
        assert c.get(f"/v1/models/{base.id}/weights").status_code == 200
    path.write_bytes(b"garbage")
    with TestClient(create_app(settings, start_runner=False)) as c:
        r = c.get(f"/v1/models/{base.id}/weights")
        assert r.status_code == 200 and r.headers["x-gfm-sha256"] == base.sha256


# --- pinning -------------------------------------------------------------------------------
INFER, ADMIN = "infer-token-hostile", "admin-token-hostile"


def test_infer_tokens_pin_only_accepted_versions_of_their_camera(tmp_path, synthetic_clip):
    settings = make_settings(tmp_path, infer_tokens=[INFER], admin_tokens=[ADMIN])
    with TestClient(create_app(settings, start_runner=False)) as c:
        admin, infer = {"Authorization": f"Bearer {ADMIN}"}, {"Authorization": f"Bearer {INFER}"}
        for cam_id in ("a", "b"):
            assert c.put(f"/v1/cameras/{cam_id}", json=synthetic_clip.camera_body(), headers=admin).status_code == 201
        reg = c.app.state.ctx.registry
        base = reg.default_version()
        data = reg.store.blobs.get(base.sha256)
        meta = dict(source="adaptation", config=base.config, parent_id=base.id, clip_ids=())
        rejected = reg.register(data, NewVersion(status="rejected", provenance=Provenance(note="1"), camera_id="a", **meta))
        other = reg.register(data, NewVersion(status="accepted", provenance=Provenance(note="2"), camera_id="b", **meta))
        own = reg.register(data, NewVersion(status="accepted", provenance=Provenance(note="3"), camera_id="a", **meta))
        img = png(synthetic_clip.images[0])

        def infer_as(headers, version):  # noqa: ANN001, ANN202
            return c.post("/v1/infer", files={"image": ("f", img)}, data={"camera_id": "a", "version": str(version)},
                          headers=headers)

        assert_error(infer_as(infer, rejected.id), 403, "version_not_servable")
        assert_error(infer_as(infer, other.id), 403, "version_camera_mismatch")
        assert infer_as(infer, own.id).json()["model_version"] == own.id
        assert infer_as(infer, base.id).json()["model_version"] == base.id
        assert infer_as(admin, rejected.id).json()["model_version"] == rejected.id  # admin may pin anything
        assert infer_as(admin, other.id).json()["model_version"] == other.id


def test_auth_is_decided_before_the_body(tmp_path):
    settings = make_settings(tmp_path, infer_tokens=[INFER], admin_tokens=[ADMIN], max_json_bytes=1024)
    with TestClient(create_app(settings, start_runner=False)) as c:
        # no token: 401 even though the body is far over the limit (auth comes first)
        r = c.put("/v1/cameras/x", content=b"x" * 10_000, headers={"Content-Type": "application/json"})
        assert_error(r, 401, "missing_token")
        r = c.post("/v1/clips", content=b"x" * 10_000, headers={"Authorization": f"Bearer {INFER}",
                                                               "Content-Type": "multipart/form-data; boundary=b"})
        assert_error(r, 403, "insufficient_scope")
        r = c.put("/v1/cameras/x", content=b"x" * 10_000, headers={"Authorization": f"Bearer {ADMIN}",
                                                                  "Content-Type": "application/json"})
        assert_error(r, 413, "body_too_large")
        assert r.headers.get("x-request-id")


# --- streams -------------------------------------------------------------------------------
def test_frame_evicted_before_the_response_is_still_acknowledged(tmp_path, synthetic_clip):
    """A concurrent post can evict a new frame from a small buffer right after it is
    stored; the response must not depend on re-reading it (a SQLite trigger plays the
    concurrent post)."""
    with TestClient(create_app(make_settings(tmp_path), start_runner=False)) as c:
        c.put("/v1/cameras/s", json=synthetic_clip.camera_body())
        with c.app.state.ctx.store.db.transaction() as conn:
            conn.execute("CREATE TRIGGER evict AFTER INSERT ON stream_frames BEGIN "
                         "DELETE FROM stream_frames WHERE id = NEW.id; END")
        r = c.post("/v1/cameras/s/frames", files={"image": ("f", png(synthetic_clip.images[0]))})
        assert r.status_code == 201, r.text
        assert r.json()["frame"]["sha256"]


# --- disk full -----------------------------------------------------------------------------
@pytest.fixture()
def small_fs():
    # a directory of its own under /tmp, open to traverse: PostgreSQL runs as another user
    mnt = Path(tempfile.mkdtemp(prefix="gfm-small-fs-"))
    mnt.chmod(0o755)
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48m,mode=0755", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        mnt.rmdir()
        pytest.skip("needs root and tmpfs to make a small file system")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
        mnt.rmdir()


def _fill(directory):  # noqa: ANN001, ANN202
    """Fill the file system of ``directory`` with one file; returns it."""
    filler = directory / "filler"
    with open(filler, "wb") as f:
        try:
            while True:
                f.write(b"\1" * (1 << 16))
                f.flush()
        except OSError:
            pass
    return filler


def test_disk_full_is_507_and_readyz_says_so(small_fs, synthetic_clip):
    settings = make_settings(small_fs / "data", ready_probe_interval_s=0)  # every /readyz probes
    with TestClient(create_app(settings, start_runner=False)) as c:
        c.put("/v1/cameras/full", json=synthetic_clip.camera_body())
        assert c.get("/readyz").json()["store_writable"] is True
        filler = _fill(small_fs)
        try:
            noise = np.random.default_rng(1).integers(0, 255, (H, W, 3), dtype=np.uint8)
            r = c.post("/v1/cameras/full/frames", files={"image": ("f", png(noise))})
            assert_error(r, 507, "insufficient_storage")
            ready = c.get("/readyz")
            assert ready.status_code == 503 and ready.json()["store_writable"] is False
        finally:
            filler.unlink()
        assert c.get("/readyz").json()["store_writable"] is True


@pytest.mark.slow
def test_postgres_disk_full_is_507_and_nothing_is_half_stored(small_fs, pg_server, synthetic_clip, tmp_path):
    # the database's tables live on the small file system (a tablespace), the blobs elsewhere
    tables = small_fs / "tables"
    tables.mkdir()
    url = pg_server.create_database(tables)
    try:
        with TestClient(create_app(make_settings(tmp_path / "data", database_url=url), start_runner=False)) as c:
            assert c.put("/v1/cameras/first", json=synthetic_clip.camera_body()).status_code == 201
            filler = _fill(small_fs)
            try:
                statuses = []
                for k in range(400):  # rows fill the pages the tables have, then a new page is refused
                    statuses.append(c.put(f"/v1/cameras/cam{k:03d}", json=synthetic_clip.camera_body()).status_code)
                    if statuses[-1] != 201:
                        break
                assert statuses[-1] == 507, statuses[-5:]
                r = c.put("/v1/cameras/after", json=synthetic_clip.camera_body())
                assert_error(r, 507, "insufficient_storage")
                stored = c.get("/v1/cameras").json()["count"]
                assert stored == 1 + statuses.count(201)  # every 201 is stored, no refused write is
            finally:
                filler.unlink()
            assert c.put("/v1/cameras/after", json=synthetic_clip.camera_body()).status_code == 201
    finally:  # before the small file system goes: the session's later tests share the cluster
        pg_server.drop_database(url)


def test_storage_full_knows_each_engines_words():
    psycopg = client_module("psycopg")
    ClientError = client_module("botocore.exceptions").ClientError  # noqa: N806 - the class

    from gfm_service.middleware import storage_full

    assert storage_full(psycopg.errors.DiskFull("could not extend file"))
    assert not storage_full(psycopg.errors.UniqueViolation("duplicate key"))
    full = ClientError({"Error": {"Code": "XMinioStorageFull", "Message": "Storage backend has reached its minimum "
                                  "free drive threshold"}, "ResponseMetadata": {"HTTPStatusCode": 507}}, "PutObject")
    assert storage_full(full)
    assert not storage_full(ClientError({"Error": {"Code": "NoSuchKey"}, "ResponseMetadata": {"HTTPStatusCode": 404}},
                                        "GetObject"))
    try:
        try:
            raise OSError(28, "No space left on device")
        except OSError as cause:
            raise RuntimeError("write failed") from cause
    except RuntimeError as wrapped:
        assert storage_full(wrapped)  # found along the cause chain


def test_errors_carry_a_request_id(client):
    r = client.get("/v1/cameras/nope")
    assert r.status_code == 404 and len(r.headers["x-request-id"]) == 16
