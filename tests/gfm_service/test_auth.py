"""Bearer tokens: 401 without/with an unknown token, 403 for the wrong scope; ops endpoints open."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from service_support import assert_error, make_settings, png
from gfm_service.app import create_app
from gfm_service.settings import Settings

INFER, ADMIN = "infer-token-123", "admin-token-456"
CAMERA = {"intrinsics": {"fx": 100.0, "fy": 90.0, "cx": 63.5, "cy": 31.5, "width": 128, "height": 64},
          "camera_height": 1.5}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("auth"), infer_tokens=[INFER], admin_tokens=[ADMIN])
    with TestClient(create_app(settings, start_runner=False)) as c:
        yield c


def _h(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_ops_endpoints_are_open(client):
    assert client.get("/healthz").status_code == 200
    assert client.get("/readyz").status_code == 200
    assert client.get("/metrics").status_code == 200


def test_missing_and_unknown_token_401(client):
    assert_error(client.get("/v1/cameras"), 401, "missing_token")
    assert_error(client.get("/v1/cameras", headers=_h("nope-nope-nope")), 401, "invalid_token")
    assert client.get("/v1/cameras").headers["www-authenticate"] == "Bearer"


def test_infer_scope_reads_and_infers_but_cannot_write(client, synthetic_clip):
    assert client.get("/v1/cameras", headers=_h(INFER)).status_code == 200
    assert client.get("/v1/models", headers=_h(INFER)).status_code == 200
    assert_error(client.put("/v1/cameras/c1", json=CAMERA, headers=_h(INFER)), 403, "insufficient_scope")
    assert_error(client.post("/v1/adaptations", json={"camera_id": "c1", "clip_ids": [1]}, headers=_h(INFER)), 403)
    assert_error(client.post("/v1/clips", data={"camera_id": "c1"}, files={"file": ("x", b"x")}, headers=_h(INFER)), 403)
    r = client.post("/v1/infer", headers=_h(INFER), files={"image": ("f", png(synthetic_clip.images[0]))},
                    data={"fx": "100", "fy": "90", "cx": "63.5", "cy": "31.5", "width": "128", "height": "64",
                          "camera_height": "1.5", "outputs": "gamma"})
    assert r.status_code == 200, r.text


def test_admin_scope_writes(client):
    assert client.put("/v1/cameras/c1", json=CAMERA, headers=_h(ADMIN)).status_code in (200, 201)
    assert client.get("/v1/cameras/c1", headers=_h(ADMIN)).status_code == 200


def test_exposed_without_tokens_is_flagged():
    assert Settings(host="0.0.0.0").exposed_without_auth
    assert not Settings(host="127.0.0.1").exposed_without_auth
    assert not Settings(host="0.0.0.0", admin_tokens=[ADMIN]).exposed_without_auth
    with pytest.raises(ValueError):
        Settings(admin_tokens=["short"])
