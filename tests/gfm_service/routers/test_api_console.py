"""The console's API pieces: ``GET /v1/whoami``, a buffered frame's image, the buffer's
capacity, and the static console under ``/ui`` (open, same-origin only, no traversal,
every module it imports shipped)."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.routers.ui import STATIC_DIR
from service_support import assert_error, make_settings, png

INFER, READ, ADMIN = "infer-console-token", "read-console-token", "admin-console-token"


def _h(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def client(tmp_path_factory, synthetic_clip):
    settings = make_settings(tmp_path_factory.mktemp("console"), infer_tokens=[INFER], read_tokens=[READ],
                             admin_tokens=[ADMIN],
                             stream_buffer_size=4)
    with TestClient(create_app(settings, start_runner=False)) as c:
        assert c.put("/v1/cameras/cam", json=synthetic_clip.camera_body(), headers=_h(ADMIN)).status_code == 201
        yield c


def test_whoami_names_the_strongest_scope(client):
    every = ["infer", "ingest", "read", "admin"]
    assert client.get("/v1/whoami", headers=_h(ADMIN)).json() == {"scope": "admin", "scopes": every, "cameras": None,
                                                                  "auth_enabled": True}
    assert client.get("/v1/whoami", headers=_h(INFER)).json() == {"scope": "infer", "scopes": ["infer"],
                                                                  "cameras": None, "auth_enabled": True}
    assert_error(client.get("/v1/whoami"), 401, "missing_token")
    assert_error(client.get("/v1/whoami", headers=_h("not-a-token")), 401, "invalid_token")


def test_whoami_without_auth_is_admin(tmp_path):
    with TestClient(create_app(make_settings(tmp_path), start_runner=False)) as c:
        assert c.get("/v1/whoami").json() == {"scope": "admin", "scopes": ["infer", "ingest", "read", "admin"],
                                              "cameras": None, "auth_enabled": False}


def test_frame_image_and_buffer_capacity(client, synthetic_clip):
    posted = []
    for img in synthetic_clip.images[:5]:
        r = client.post("/v1/cameras/cam/frames", files={"image": ("f.png", png(img))}, headers=_h(ADMIN))
        assert r.status_code == 201, r.text
        posted.append((r.json()["frame"]["id"], png(img)))
    assert_error(client.get("/v1/cameras/cam/frames", headers=_h(INFER)), 403, "insufficient_scope")  # raw frames
    listing = client.get("/v1/cameras/cam/frames", headers=_h(READ)).json()
    assert (listing["count"], listing["capacity"]) == (4, 4)
    last_id, last_png = posted[-1]
    r = client.get(f"/v1/cameras/cam/frames/{last_id}/image", headers=_h(READ))
    assert r.status_code == 200 and r.headers["content-type"] == "image/png" and r.content == last_png
    assert_error(client.get(f"/v1/cameras/cam/frames/{posted[0][0]}/image", headers=_h(READ)), 404, "frame_not_found")
    assert_error(client.get(f"/v1/cameras/ghost/frames/{last_id}/image", headers=_h(READ)), 404, "camera_not_found")
    assert client.put("/v1/cameras/other", json=synthetic_clip.camera_body(), headers=_h(ADMIN)).status_code == 201
    assert_error(client.get(f"/v1/cameras/other/frames/{last_id}/image", headers=_h(READ)), 404, "frame_not_found")
    assert_error(client.get(f"/v1/cameras/cam/frames/{last_id}/image"), 401, "missing_token")


def test_console_is_served_without_a_token(client):
    r = client.get("/ui", follow_redirects=False)
    assert r.status_code == 308 and r.headers["location"] == "/ui/"
    page = client.get("/ui/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    csp = page.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "connect-src 'self'" in csp
    assert client.get("/ui/js/app.js").headers["content-type"].startswith("text/javascript")
    assert client.get("/ui/console.css").headers["content-type"].startswith("text/css")


@pytest.mark.parametrize("path", ["/ui/%2e%2e/routers/ui.py", "/ui/js/%2e%2e/%2e%2e/%2e%2e/app.py", "/ui/nope.js",
                                  "/ui/js", "/ui/%2e%2e%2f%2e%2e%2fapp.py"])
def test_console_serves_only_its_own_files(client, path):
    assert client.get(path).status_code == 404


def test_every_module_and_asset_the_console_loads_is_shipped():
    """No CDN and no build step: every import and every link resolves to a file shipped here."""
    index = (STATIC_DIR / "index.html").read_text()
    refs = [(STATIC_DIR, ref) for ref in re.findall(r'(?:src|href)="([^"#]+)"', index) if ref != "data:,"]
    for js in STATIC_DIR.rglob("*.js"):
        refs += [(js.parent, ref) for ref in re.findall(r'^import .* from "([^"]+)";$', js.read_text(), re.M)]
    assert len(refs) > 10
    for base, ref in refs:
        assert not re.match(r"^(https?:)?//", ref), ref
        assert (base / ref).resolve().is_file(), ref
