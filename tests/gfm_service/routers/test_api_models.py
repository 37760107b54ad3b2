"""Registry routes: list/get, weights download with ETag, validated import, promote/rollback."""

from __future__ import annotations

import hashlib

import torch

from service_support import assert_error, png
from gfm_service.schemas.models import Provenance
from gfm_service.services.weights import checkpoint_to_bytes, load_weights, provenance_of


def test_list_get_and_download_with_etag(app_client):
    models = app_client.get("/v1/models").json()
    assert models["count"] >= 1 and models["data"][0]["source"] == "base"
    v = app_client.get("/v1/models/1").json()
    r = app_client.get("/v1/models/1/weights")
    assert r.status_code == 200 and hashlib.sha256(r.content).hexdigest() == v["sha256"] == r.headers["etag"].strip('"')
    assert app_client.get("/v1/models/1/weights", headers={"If-None-Match": r.headers["etag"]}).status_code == 304
    assert_error(app_client.get("/v1/models/999"), 404, "version_not_found")
    assert_error(app_client.get("/v1/models/999/weights"), 404, "version_not_found")


def test_import_validates_then_promote_and_rollback(app_client, camera):
    base = app_client.get("/v1/models/1/weights").content
    model = load_weights(base).model
    with torch.no_grad():
        next(model.parameters()).add_(0.01)
    data = checkpoint_to_bytes(model, Provenance(trained=True, note="test"))
    r = app_client.post("/v1/models", files={"weights": ("m.safetensors", data)}, data={"camera_id": camera, "parent_id": "1"})
    assert r.status_code == 201, r.text
    new = r.json()
    assert new["source"] == "import" and new["status"] == "accepted" and new["parent_id"] == 1
    assert app_client.get("/v1/models", params={"camera_id": camera}).json()["count"] >= 2

    prod = app_client.put(f"/v1/cameras/{camera}/production", json={"version": new["id"]}).json()
    assert prod["version"] == new["id"] and not prod["is_default"]
    assert app_client.get(f"/v1/cameras/{camera}").json()["production_version"] == new["id"]
    back = app_client.put(f"/v1/cameras/{camera}/production", json={"rollback": True}).json()
    assert back["version"] == 1 and [e["action"] for e in back["history"]][-2:] == ["promote", "rollback"]
    assert_error(app_client.put(f"/v1/cameras/{camera}/production", json={}), 422, "validation_error")
    assert_error(app_client.put(f"/v1/cameras/{camera}/production", json={"version": 999}), 404, "version_not_found")


def test_import_rejects_garbage_and_stores_nothing(app_client):
    n = app_client.get("/v1/models").json()["count"]
    assert_error(app_client.post("/v1/models", files={"weights": ("m", b"not safetensors")}), 422, "invalid_weights")
    base = bytearray(app_client.get("/v1/models/1/weights").content)
    assert_error(app_client.post("/v1/models", files={"weights": ("m", bytes(base[: len(base) // 2]))}), 422,
                 "invalid_weights")
    assert_error(app_client.post("/v1/models", files={"weights": ("m", bytes(base))}, data={"camera_id": "ghost"}), 404)
    assert app_client.get("/v1/models").json()["count"] == n


def test_hot_swap_request_in_flight_keeps_its_version(app_client, camera, synthetic_clip):
    """Promote *during* a forward pass: that request reports (and used) the old version,
    the next one the new version."""
    ctx = app_client.app.state.ctx
    base = app_client.get("/v1/models/1/weights").content
    new = app_client.post("/v1/models", files={"weights": ("m", base)}, data={"camera_id": camera, "note": "swap"}).json()
    app_client.put(f"/v1/cameras/{camera}/production", json={"version": 1})
    old_model = ctx.cache.get(1).model
    original = old_model.forward

    def forward_then_promote(image, **kwargs):  # noqa: ANN001, ANN003, ANN202
        ctx.registry.promote(camera, new["id"])
        return original(image, **kwargs)

    old_model.forward = forward_then_promote
    try:
        r = app_client.post("/v1/infer", files={"image": ("f", png(synthetic_clip.images[0]))},
                            data={"camera_id": camera, "outputs": "gamma"})
    finally:
        old_model.forward = original
    assert r.json()["model_version"] == 1
    r = app_client.post("/v1/infer", files={"image": ("f", png(synthetic_clip.images[0]))},
                        data={"camera_id": camera, "outputs": "gamma"})
    assert r.json()["model_version"] == new["id"]
    app_client.put(f"/v1/cameras/{camera}/production", json={"rollback": True})
