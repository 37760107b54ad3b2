"""Adapter versions through the service: imported as 0.9 MB files on a base version, served
per camera on one shared base (each answer names the version the camera's pointer holds and
equals ``predict()`` with the merged checkpoint the service hands out), downloaded merged or
as the adapter, refused when their base is unknown or damaged; and, slow, the same on real
replicas (two ``gfm serve`` processes on one store) for 50 cameras in random order, with
promotion and rollback seen by every replica on the next request."""

from __future__ import annotations

import hashlib
import io
import json
import random
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.schemas.inference import META_HEADER
from live_server import LiveServer
from models.adapters import adapter_bytes, extract_adapter, is_adapter, perturbed
from models.camera import PinholeCamera
from models.checkpoint import checkpoint_bytes, load_checkpoint
from models.predict import for_inference, predict
from service_support import H, W, SyntheticClip, assert_error, make_settings, png

CAMERAS = 6


def make_adapter(base: bytes, seed: int) -> bytes:
    """An adapter file on ``base``: every adapter parameter of it moved by a seeded amount."""
    model = perturbed(load_checkpoint(base).model, seed)
    return adapter_bytes(extract_adapter(model), model.config, hashlib.sha256(base).hexdigest(), {"note": f"seed {seed}"})


def infer(post, url: str, image: bytes, camera_id: str) -> tuple[dict, dict[str, np.ndarray]]:  # noqa: ANN001
    r = post(f"{url}/v1/infer", files={"image": ("f.png", image)}, data={"camera_id": camera_id, "format": "npz"})
    assert r.status_code == 200, r.text
    return json.loads(r.headers[META_HEADER]), dict(np.load(io.BytesIO(r.content)))


def assert_matches_merged(meta: dict, maps: dict[str, np.ndarray], merged: bytes, rgb: np.ndarray,
                          clip: SyntheticClip) -> None:
    """The service's answer equals ``predict()`` with the merged checkpoint (1e-5 in gamma:
    the shared base folds each BatchNorm into one scale and shift)."""
    model = for_inference(load_checkpoint(merged).model)
    camera = PinholeCamera.from_matrix(clip.K, W, H, clip.camera_height)
    ref = predict(model, rgb, camera, input_size=(meta["width"], meta["height"]))
    np.testing.assert_allclose(maps["gamma"], ref.gamma, atol=1e-5, rtol=0)
    np.testing.assert_allclose(meta["normal"], ref.normal, atol=1e-5)
    np.testing.assert_array_equal(maps["valid"], ref.valid)


@pytest.fixture()
def app(tmp_path: Path, backend, synthetic_clip: SyntheticClip) -> Iterator[TestClient]:  # noqa: ANN001
    with TestClient(create_app(make_settings(tmp_path, backend), start_runner=False)) as c:
        for i in range(CAMERAS):
            assert c.put(f"/v1/cameras/cam{i}", json=synthetic_clip.camera_body()).status_code == 201
        yield c


def _import(c: TestClient, data: bytes, camera_id: str | None) -> dict:
    form = {} if camera_id is None else {"camera_id": camera_id}
    r = c.post("/v1/models", files={"weights": ("a.safetensors", data)}, data=form)
    assert r.status_code == 201, r.text
    return r.json()


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgres-s3", marks=pytest.mark.slow)], indirect=True)
def test_each_camera_is_served_its_adapter_on_the_shared_base(app: TestClient, synthetic_clip: SyntheticClip):
    base = app.get("/v1/models/1/weights").content
    adapters = {f"cam{i}": make_adapter(base, i) for i in range(CAMERAS)}
    versions = {}
    for cam, data in adapters.items():
        v = _import(app, data, cam)
        assert v["kind"] == "adapter" and v["base_id"] == 1 and v["size"] == len(data) < 1_000_000
        assert v["sha256"] == hashlib.sha256(data).hexdigest() and v["merged_sha256"] is None  # built on demand
        assert app.put(f"/v1/cameras/{cam}/production", json={"version": v["id"]}).status_code == 200
        versions[cam] = v
    rgb = synthetic_clip.images[1]
    image = png(rgb)
    order = [f"cam{i}" for i in range(CAMERAS)] * 2
    random.Random(0).shuffle(order)
    merged = {}
    for cam in order:
        meta, maps = infer(app.post, "", image, cam)
        assert meta["model_version"] == versions[cam]["id"]
        if cam not in merged:
            r = app.get(f"/v1/models/{versions[cam]['id']}/weights")
            recorded = app.get(f"/v1/models/{versions[cam]['id']}").json()["merged_sha256"]  # on the first build
            assert r.status_code == 200 and r.headers["etag"] == f'"{recorded}"'
            assert hashlib.sha256(r.content).hexdigest() == recorded
            assert app.get(f"/v1/models/{versions[cam]['id']}/weights").content == r.content  # the same bytes again
            assert not is_adapter(r.content)  # a standalone checkpoint, as fleet tooling expects
            versions[cam]["merged_sha256"] = recorded
            merged[cam] = r.content
        assert_matches_merged(meta, maps, merged[cam], rgb, synthetic_clip)
    first, second = (infer(app.post, "", image, cam)[1]["gamma"] for cam in ("cam0", "cam1"))
    assert np.abs(first - second).max() > 1e-3  # the cameras' adapters do differ
    own = app.get(f"/v1/models/{versions['cam0']['id']}/weights", params={"format": "adapter"})
    assert own.content == adapters["cam0"] and own.headers["etag"] == f'"{versions["cam0"]["sha256"]}"'
    assert app.get(f"/v1/models/{versions['cam0']['id']}/weights",
                   headers={"If-None-Match": f'"{versions["cam0"]["merged_sha256"]}"'}).status_code == 304
    assert_error(app.get("/v1/models/1/weights", params={"format": "adapter"}), 422, "not_an_adapter")
    metrics = {line.rsplit(" ", 1)[0]: float(line.rsplit(" ", 1)[1])
               for line in app.get("/metrics").text.splitlines() if line and not line.startswith("#")}
    assert metrics['gfm_loaded_model_versions{kind="adapter"}'] == CAMERAS
    assert metrics['gfm_model_cache_misses{kind="adapter"}'] == CAMERAS and metrics["gfm_model_cache_shared_bases"] == 1
    assert metrics['gfm_model_cache_hits{kind="adapter"}'] >= len(order) - CAMERAS
    assert 0 < metrics["gfm_model_cache_adapter_bytes"] < CAMERAS * 1_000_000


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_adapters_without_their_base_or_that_do_not_fit_are_refused(app: TestClient):
    base = app.get("/v1/models/1/weights").content
    model = perturbed(load_checkpoint(base).model, 0)
    tensors = extract_adapter(model)
    foreign = adapter_bytes(tensors, model.config, "ab" * 32, {})
    assert_error(app.post("/v1/models", files={"weights": ("a", foreign)}), 409, "base_not_found")
    tensors["decoder.heads.0.bias"] = torch.zeros(2)  # names the base, but a tensor is not its shape
    wrong = adapter_bytes(tensors, model.config, hashlib.sha256(base).hexdigest(), {})
    assert_error(app.post("/v1/models", files={"weights": ("a", wrong)}), 422, "invalid_weights")
    before = app.get("/v1/models").json()["count"]
    assert before == 1  # nothing refused was registered


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_a_damaged_or_missing_base_takes_its_adapters_out_of_service(app: TestClient, synthetic_clip: SyntheticClip):
    shipped = load_checkpoint(app.get("/v1/models/1/weights").content).model
    base_v = _import(app, checkpoint_bytes(shipped, {"note": "a base of our own"}), None)  # not the shipped file
    base = app.get(f"/v1/models/{base_v['id']}/weights").content
    first, second = (_import(app, make_adapter(base, s), cam) for s, cam in ((1, "cam1"), (2, "cam2")))
    for v, cam in ((first, "cam1"), (second, "cam2")):
        assert v["base_id"] == base_v["id"]
        assert app.put(f"/v1/cameras/{cam}/production", json={"version": v["id"]}).status_code == 200
    blobs = app.app.state.ctx.store.blobs
    path = blobs.path(base_v["sha256"])
    raw = bytearray(path.read_bytes())
    raw[-1000:-600] = bytes(400)
    path.write_bytes(bytes(raw))
    r = app.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[0]))}, data={"camera_id": "cam1"})
    assert_error(r, 503, "weights_corrupt")  # never a silent fallback to another model
    assert_error(app.get(f"/v1/models/{first['id']}/weights"), 503, "weights_corrupt")  # nor a merge of damaged bytes
    path.unlink()
    r = app.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[0]))}, data={"camera_id": "cam2"})
    assert_error(r, 503, "weights_missing")
    r = app.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[0]))}, data={"camera_id": "cam0"})
    assert r.status_code == 200  # a camera on the intact shipped base is unaffected


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["sqlite", "postgres-s3"], indirect=True)
def test_fifty_cameras_on_two_replicas(tmp_path: Path, backend, synthetic_clip: SyntheticClip):  # noqa: ANN001
    """Real servers on one store (two replicas on PostgreSQL + S3; the embedded SQLite store
    has one server): 50 cameras with adapter versions, inferred in random order through either
    replica, each answer the camera's production version and equal to predict() with its merged
    checkpoint; promotion and rollback on one replica are seen on the next request through the
    other."""
    env = {f"GFM_{k.upper()}": str(v) for k, v in backend.overrides(tmp_path / "store").items()}
    env["GFM_MODEL_WIDTH"], env["GFM_MODEL_HEIGHT"] = str(W), str(H)
    a = LiveServer(tmp_path / "a", env).start()
    b = LiveServer(tmp_path / "b", env).start() if backend.name == "postgres-s3" else a
    try:
        cams = [f"fleet{i:02d}" for i in range(50)]
        base = httpx.get(f"{a.url}/v1/models/1/weights", timeout=60).content
        versions = {}
        for i, cam in enumerate(cams):
            server = a if i % 2 == 0 else b
            assert httpx.put(f"{server.url}/v1/cameras/{cam}", json=synthetic_clip.camera_body(), timeout=30).status_code == 201
            r = httpx.post(f"{server.url}/v1/models", files={"weights": ("a", make_adapter(base, i))},
                           data={"camera_id": cam}, timeout=60)
            assert r.status_code == 201, r.text
            versions[cam] = r.json()
            assert httpx.put(f"{server.url}/v1/cameras/{cam}/production", json={"version": versions[cam]["id"]},
                             timeout=30).status_code == 200
        rgb = synthetic_clip.images[2]
        image = png(rgb)
        rng = random.Random(1)
        order = cams * 2
        rng.shuffle(order)
        checked: set[str] = set()
        for n, cam in enumerate(order):
            server = a if n % 2 else b
            meta, maps = infer(lambda *x, **k: httpx.post(*x, timeout=60, **k), server.url, image, cam)
            assert meta["model_version"] == versions[cam]["id"]
            if cam not in checked and len(checked) < 10:  # ten cameras against their merged download
                merged = httpx.get(f"{server.url}/v1/models/{versions[cam]['id']}/weights", timeout=60).content
                recorded = httpx.get(f"{a.url}/v1/models/{versions[cam]['id']}", timeout=30).json()["merged_sha256"]
                assert hashlib.sha256(merged).hexdigest() == recorded  # recorded by whichever replica built it
                assert_matches_merged(meta, maps, merged, rgb, synthetic_clip)
                checked.add(cam)
        # a second adapter for one camera: promoted on A, seen through B; rolled back on B, seen through A
        cam = cams[7]
        r = httpx.post(f"{a.url}/v1/models", files={"weights": ("a", make_adapter(base, 1000))}, data={"camera_id": cam},
                       timeout=60)
        newer = r.json()["id"]
        assert httpx.put(f"{a.url}/v1/cameras/{cam}/production", json={"version": newer}, timeout=30).status_code == 200
        assert infer(lambda *x, **k: httpx.post(*x, timeout=60, **k), b.url, image, cam)[0]["model_version"] == newer
        assert httpx.put(f"{b.url}/v1/cameras/{cam}/production", json={"rollback": True}, timeout=30).status_code == 200
        assert (infer(lambda *x, **k: httpx.post(*x, timeout=60, **k), a.url, image, cam)[0]["model_version"]
                == versions[cam]["id"])
    finally:
        a.stop()
        b.stop()
