"""The scope table of docs/SECURITY.md, route by route, for each kind of token: the test reads the
table, checks that it lists every route of the app, and sends each route a request with each token
(a camera token on its own camera and on another's). Then the checks that need a resource: the
camera a form names, a version's status and camera, what lists leave out."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.schemas.models import Provenance
from gfm_service.services.registry import NewVersion
from service_support import assert_error, make_settings, png, zip_bytes

TOKENS = {"infer": "infer-token-0001", "camera": "camera-token-0001", "read": "read-token-0001",
          "admin": "admin-token-0001"}
OPEN = {"/healthz", "/readyz", "/metrics"}
SECURITY = Path(__file__).resolve().parents[2] / "docs" / "SECURITY.md"


def _table() -> dict[tuple[str, str], dict[str, str]]:
    """``(METHOD, path template) -> {token kind: cell}`` from the route table of docs/SECURITY.md."""
    rows = {}
    for line in SECURITY.read_text().splitlines():
        m = re.match(r"\| `(GET|PUT|POST|DELETE) (/v1/[^`]*)` \|(.*)\|$", line)
        if m:
            cells = [c.strip() for c in m.group(3).split("|")]
            rows[(m.group(1), m.group(2))] = dict(zip(("infer", "camera", "read", "admin"), cells, strict=True))
    return rows


def _h(kind: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKENS[kind]}"}


@pytest.fixture(scope="module")
def client(tmp_path_factory, synthetic_clip):  # noqa: ANN001, ANN201
    settings = make_settings(tmp_path_factory.mktemp("scopes"), infer_tokens=[TOKENS["infer"]],
                             camera_tokens={TOKENS["camera"]: ["cam-a"]}, read_tokens=[TOKENS["read"]],
                             admin_tokens=[TOKENS["admin"]], blob_sweep_interval_s=0)
    with TestClient(create_app(settings, start_runner=False)) as c:
        registry = c.app.state.ctx.registry
        ids: dict[str, int] = {}
        for cam in ("cam-a", "cam-b"):
            assert c.put(f"/v1/cameras/{cam}", json=synthetic_clip.camera_body(), headers=_h("admin")).status_code == 201
            frame = c.post(f"/v1/cameras/{cam}/frames", files={"image": ("f.png", png(synthetic_clip.images[0]))},
                           headers=_h("admin"))
            assert frame.status_code == 201, frame.text
            ids[f"frame-{cam}"] = frame.json()["frame"]["id"]
            ids[f"accepted-{cam}"] = registry.register(f"accepted {cam}".encode(), NewVersion(
                source="adaptation", status="accepted", config={}, provenance=Provenance(), camera_id=cam)).id
        ids["rejected-cam-a"] = registry.register(b"rejected", NewVersion(
            source="adaptation", status="rejected", config={}, provenance=Provenance(), camera_id="cam-a")).id
        clip = c.post("/v1/clips", files={"file": ("c.zip", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                      data={"camera_id": "cam-a"}, headers=_h("admin"))
        assert clip.status_code == 201, clip.text
        ids["clip"] = clip.json()["clip"]["id"]
        job = c.post("/v1/adaptations", json={"camera_id": "cam-a", "clip_ids": [ids["clip"]], "steps": 2},
                     headers=_h("admin"))
        assert job.status_code == 202, job.text
        ids["job"] = job.json()["id"]
        # cancelled, so that its event stream ends at once (a queued job's streams until it runs)
        assert c.post(f"/v1/adaptations/{ids['job']}/cancel", headers=_h("admin")).status_code == 200
        ids["base"] = registry.default_version().id
        c.ids = ids  # type: ignore[attr-defined]
        yield c


def _path(method: str, template: str, ids: dict[str, int], camera: str) -> str:
    """A concrete path: real ids for reads; ids that do not exist for deletes (an allowed delete is
    then a 404, not a deletion that later requests would miss)."""
    if method == "DELETE":
        return template.format(camera_id=camera, clip_id=999_999, version=999_999)
    return template.format(camera_id=camera, frame_id=ids[f"frame-{camera}"], clip_id=ids["clip"],
                           job_id=ids["job"], version=ids["base"])


def test_the_table_lists_every_route_of_the_app(client):
    routes = {(m.upper(), p) for p, ops in client.app.openapi()["paths"].items() for m in ops}
    assert {(m, p) for m, p in routes if p not in OPEN} == set(_table())


@pytest.mark.parametrize("kind", list(TOKENS))
def test_every_route_answers_each_token_as_the_table_says(client, kind):
    for (method, template), cells in _table().items():
        cell = cells[kind]
        cameras = ["cam-a", "cam-b"] if "{camera_id}" in template else ["cam-a"]
        for camera in cameras:
            path = _path(method, template, client.ids, camera)
            r = client.request(method, path, headers=_h(kind))
            allowed = cell in ("yes", "accepted", "accepted, own") or (cell == "own" and camera == "cam-a")
            where = f"{kind} token, {method} {path} ({cell})"
            if allowed:
                assert r.status_code not in (401, 403), f"{where}: {r.status_code} {r.text}"
            else:
                assert r.status_code == 403, f"{where}: {r.status_code} {r.text}"
                want = "camera_not_allowed" if cell == "own" else "insufficient_scope"
                assert r.json()["error"]["code"] == want, where
        r = client.request(method, _path(method, template, client.ids, "cam-a"))
        assert_error(r, 401, "missing_token")


def test_a_camera_token_acts_on_its_own_cameras_only(client, synthetic_clip):
    cam = _h("camera")
    image = {"image": ("f.png", png(synthetic_clip.images[1]))}
    assert [c["id"] for c in client.get("/v1/cameras", headers=cam).json()["data"]] == ["cam-a"]
    assert client.post("/v1/infer", files=image, data={"camera_id": "cam-a"}, headers=cam).status_code == 200
    assert_error(client.post("/v1/infer", files=image, data={"camera_id": "cam-b"}, headers=cam), 403,
                 "camera_not_allowed")
    inline = {"fx": "100", "fy": "90", "cx": "63.5", "cy": "31.5", "width": "128", "height": "64",
              "camera_height": "1.5"}
    assert_error(client.post("/v1/infer", files=image, data=inline, headers=cam), 403, "camera_not_allowed")
    posted = client.post("/v1/cameras/cam-a/frames", files=image, headers=cam)
    assert posted.status_code == 201, posted.text
    frame = posted.json()["frame"]
    got = client.get(f"/v1/cameras/cam-a/frames/{frame['id']}/image", headers=cam)
    assert got.status_code == 200 and got.content == png(synthetic_clip.images[1])
    assert_error(client.post("/v1/cameras/cam-b/frames", files=image, headers=cam), 403, "camera_not_allowed")
    ids = client.ids
    assert client.get(f"/v1/models/{ids['accepted-cam-a']}/weights", headers=cam).content == b"accepted cam-a"
    for route in (f"/v1/models/{ids['accepted-cam-b']}", f"/v1/models/{ids['accepted-cam-b']}/weights"):
        assert_error(client.get(route, headers=cam), 403, "camera_not_allowed")
    listed = {v["id"] for v in client.get("/v1/models", headers=cam).json()["data"]}
    assert listed == {ids["base"], ids["accepted-cam-a"]}


def test_rejected_versions_need_the_read_scope(client):
    ids = client.ids
    rejected = ids["rejected-cam-a"]
    for kind in ("infer", "camera"):
        for route in (f"/v1/models/{rejected}", f"/v1/models/{rejected}/weights"):
            assert_error(client.get(route, headers=_h(kind)), 403, "insufficient_scope")
        assert rejected not in {v["id"] for v in client.get("/v1/models", headers=_h(kind)).json()["data"]}
    assert {ids["accepted-cam-b"], ids["accepted-cam-a"]} <= {
        v["id"] for v in client.get("/v1/models", headers=_h("infer")).json()["data"]}
    assert client.get(f"/v1/models/{rejected}/weights", headers=_h("read")).content == b"rejected"
    assert rejected in {v["id"] for v in client.get("/v1/models", headers=_h("read")).json()["data"]}


def test_whoami_names_the_scopes_and_cameras(client):
    assert client.get("/v1/whoami", headers=_h("camera")).json() == {
        "scope": "ingest", "scopes": ["infer", "ingest"], "cameras": ["cam-a"], "auth_enabled": True}
    assert client.get("/v1/whoami", headers=_h("read")).json()["scopes"] == ["infer", "read"]
