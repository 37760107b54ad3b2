"""Clip uploads: zip/tar/poses accepted; static, short, unsafe, corrupt, oversize, wrong-size
uploads rejected with a 4xx, and a rejected upload leaves the store untouched."""

from __future__ import annotations

import io
import tarfile
import zipfile

import cv2
import numpy as np

from fastapi.testclient import TestClient

from gfm_service.app import create_app
from service_support import assert_error, make_settings, png, tar_bytes, zip_bytes


def _upload(client, camera_id: str, data: bytes, **fields):  # noqa: ANN001, ANN202
    return client.post("/v1/clips", files={"file": ("clip", data)},
                       data={"camera_id": camera_id, **{k: str(v) for k, v in fields.items()}})


def _store_state(client) -> tuple[int, int, int, int]:  # noqa: ANN001
    """Rows of clips, frames and jobs, and the blobs in the store."""
    ctx = client.app.state.ctx
    rows = tuple(int(ctx.store.db.query_one(f"SELECT COUNT(*) FROM {t}")[0]) for t in ("clips", "stream_frames", "jobs"))
    return (*rows, sum(1 for _ in ctx.store.blobs.digests()))


def test_zip_with_poses_and_tar(app_client, camera, synthetic_clip):
    r = _upload(app_client, camera, zip_bytes(synthetic_clip.images, synthetic_clip.poses))
    assert r.status_code == 201, r.text
    clip = r.json()["clip"]
    assert clip["n_frames"] == 8 and clip["has_poses"] and clip["moving_triplets"] >= 2 and len(clip["sha256"]) == 64
    assert app_client.get(f"/v1/clips/{clip['id']}").json() == clip
    r = _upload(app_client, camera, tar_bytes(synthetic_clip.images))
    assert r.status_code == 201 and not r.json()["clip"]["has_poses"]


def test_video_clip(app_client, camera, synthetic_clip, tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (128, 64))
    assert writer.isOpened()
    for img in synthetic_clip.images:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    r = _upload(app_client, camera, path.read_bytes())
    assert r.status_code == 201, r.text
    assert r.json()["clip"]["n_frames"] == 8
    assert_error(_upload(app_client, camera, b"RIFF\0\0\0\0AVI LIST" + b"\0" * 64), 422, "corrupt_video")


def test_frames_are_naturally_ordered(app_client, camera, synthetic_clip):
    names = [f"f{i}.png" for i in range(8)]  # f10 would sort before f2 lexically
    r = _upload(app_client, camera, zip_bytes(synthetic_clip.images, names=names))
    assert r.status_code == 201


def _unsafe_zip(name: str, img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for i in range(3):
            z.writestr(f"{i}.png", png(img))
        z.writestr(name, png(img))
    return buf.getvalue()


def _unsafe_tar(name: str, img: np.ndarray, symlink: bool = False) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as t:
        data = png(img)
        info = tarfile.TarInfo(name)
        if symlink:
            info.type, info.linkname = tarfile.SYMTYPE, "/etc/passwd"
            t.addfile(info)
        else:
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def test_bad_clips_are_rejected_and_nothing_is_stored(app_client, camera, synthetic_clip):
    imgs = synthetic_clip.images
    before = _store_state(app_client)
    cases = [
        (zip_bytes([imgs[0]] * 6), 422, "static_clip"),
        (zip_bytes(imgs, poses=[synthetic_clip.poses[0]] * 8), 422, "static_clip"),
        (zip_bytes(imgs[:2]), 422, "clip_too_short"),
        (_unsafe_zip("../escape.png", imgs[0]), 422, "unsafe_archive_path"),
        (_unsafe_zip("/abs.png", imgs[0]), 422, "unsafe_archive_path"),
        (_unsafe_tar("../../x.png", imgs[0]), 422, "unsafe_archive_path"),
        (_unsafe_tar("/etc/x.png", imgs[0]), 422, "unsafe_archive_path"),
        (_unsafe_tar("link.png", imgs[0], symlink=True), 422, "unsafe_archive_path"),
        (b"PK\x03\x04 this is not a zip", 422, "corrupt_archive"),
        (b"just some bytes", 422, "unsupported_clip"),
        (zip_bytes(imgs + imgs), 413, "too_many_frames"),  # fixture limit: 12 frames
        (zip_bytes([np.zeros((32, 64, 3), np.uint8)] * 4), 422, "intrinsics_size_mismatch"),
        (zip_bytes(imgs, poses=[[1, 2]] * 8), 422, "invalid_poses"),
    ]
    for data, status, code in cases:
        assert_error(_upload(app_client, camera, data), status, code)
    assert _store_state(app_client) == before


def test_unknown_camera_and_clip(app_client, synthetic_clip):
    assert_error(_upload(app_client, "ghost", zip_bytes(synthetic_clip.images)), 404, "camera_not_found")
    assert_error(app_client.get("/v1/clips/999"), 404, "clip_not_found")
    assert_error(app_client.get("/v1/clips/abc"), 422, "validation_error")


def test_archive_bomb_refused_before_unpacking(app_client, camera):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for i in range(3):
            z.writestr(f"{i}.png", b"\0" * 3_000_000)  # 9 MB unpacked from a few kB
    assert_error(_upload(app_client, camera, buf.getvalue()), 413, "archive_too_large")


def test_upload_with_adapt_starts_a_job(app_client, camera, synthetic_clip):
    r = _upload(app_client, camera, zip_bytes(synthetic_clip.images, synthetic_clip.poses), adapt="true", steps=2)
    assert r.status_code == 201, r.text
    job = app_client.get(f"/v1/adaptations/{r.json()['job_id']}").json()
    assert job["state"] == "queued" and job["spec"]["clip_ids"] == [r.json()["clip"]["id"]] and job["total"] == 2
    app_client.post(f"/v1/adaptations/{job['id']}/cancel")


def test_an_upload_refused_for_its_job_stores_nothing(tmp_path, synthetic_clip, backend):
    """A valid clip with ``adapt=true`` whose job is refused (422 ``too_many_steps``, 429
    ``queue_full``) leaves no clip row, no frame blob and no job; a stream job refused for its
    steps stores no snapshot."""
    settings = make_settings(tmp_path, backend, max_queue_length=1, max_steps=50, stream_buffer_size=8)
    with TestClient(create_app(settings, start_runner=False)) as c:
        assert c.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        clip = zip_bytes(synthetic_clip.images, synthetic_clip.poses)
        before = _store_state(c)
        assert_error(_upload(c, "cam", clip, adapt="true", steps=5_000_000), 422, "too_many_steps")
        assert _store_state(c) == before

        for img in synthetic_clip.images:  # a buffer to snapshot
            assert c.post("/v1/cameras/cam/frames", files={"image": ("f", png(img))}).status_code == 201
        before = _store_state(c)
        r = c.post("/v1/adaptations", json={"camera_id": "cam", "source": "stream", "steps": 5_000_000})
        assert_error(r, 422, "too_many_steps")
        assert _store_state(c) == before

        r = _upload(c, "cam", clip, adapt="true", steps=2)  # fills the queue (1)
        assert r.status_code == 201, r.text
        before = _store_state(c)
        other = zip_bytes([np.flipud(img) for img in synthetic_clip.images], synthetic_clip.poses)  # new bytes
        assert_error(_upload(c, "cam", other, adapt="true", steps=2), 429, "queue_full")
        assert_error(c.post("/v1/adaptations", json={"camera_id": "cam", "source": "stream", "steps": 2}), 429,
                     "queue_full")
        assert _store_state(c) == before
        assert _upload(c, "cam", other).status_code == 201  # without a job the same bytes are a valid clip
        assert _store_state(c)[0] == before[0] + 1 and _store_state(c)[3] > before[3]


def test_a_job_over_the_pixel_limit_is_refused_naming_it(tmp_path, synthetic_clip):
    """A job's clips are decoded whole in the worker: more than ``max_job_pixels`` in all is 422
    ``job_too_large`` naming the setting, for stored clips, an upload with ``adapt=true`` (which then
    stores nothing) and a stream snapshot; one clip under the limit is accepted."""
    n, (h, w) = len(synthetic_clip.images), synthetic_clip.images[0].shape[:2]
    settings = make_settings(tmp_path, max_job_pixels=int(1.5 * n * w * h), stream_buffer_size=n)
    with TestClient(create_app(settings, start_runner=False)) as c:
        assert c.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        clip = zip_bytes(synthetic_clip.images, synthetic_clip.poses)
        one = _upload(c, "cam", clip).json()["clip"]["id"]
        two = _upload(c, "cam", zip_bytes([np.flipud(i) for i in synthetic_clip.images], synthetic_clip.poses))
        body = assert_error(c.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [one, two.json()["clip"]["id"]],
                                                            "steps": 2}), 422, "job_too_large")
        assert "GFM_MAX_JOB_PIXELS" in body["message"] and str(2 * n * w * h) in body["message"]
        assert c.post("/v1/adaptations", json={"camera_id": "cam", "clip_ids": [one], "steps": 2}).status_code == 202

    small = make_settings(tmp_path / "small", max_job_pixels=n * w * h - 1, stream_buffer_size=n)
    with TestClient(create_app(small, start_runner=False)) as c:
        assert c.put("/v1/cameras/cam", json=synthetic_clip.camera_body()).status_code == 201
        before = _store_state(c)
        assert_error(_upload(c, "cam", clip, adapt="true", steps=2), 422, "job_too_large")
        assert _store_state(c) == before
        for img in synthetic_clip.images:
            assert c.post("/v1/cameras/cam/frames", files={"image": ("f", png(img))}).status_code == 201
        assert_error(c.post("/v1/adaptations", json={"camera_id": "cam", "source": "stream", "steps": 2}), 422,
                     "job_too_large")
