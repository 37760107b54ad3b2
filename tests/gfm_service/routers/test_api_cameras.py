"""Cameras: create/replace/read, validation of intrinsics, height, mounting and ids."""

from __future__ import annotations

import json
import math

import pytest
import torch

from service_support import assert_error
from gfm_service.schemas.cameras import CameraCreate, Mounting
from models.geometry import normal_from_pitch_roll

BODY = {"intrinsics": {"fx": 100.0, "fy": 90.0, "cx": 63.5, "cy": 31.5, "width": 128, "height": 64},
        "camera_height": 1.5}


def test_put_get_list(app_client):
    r = app_client.put("/v1/cameras/front-left", json=BODY)
    assert r.status_code == 201
    assert r.json()["normal_ref"] == pytest.approx([0.0, -1.0, 0.0])
    r = app_client.put("/v1/cameras/front-left", json={**BODY, "camera_height": 1.6})
    assert r.status_code == 200 and r.json()["camera_height"] == 1.6
    assert app_client.get("/v1/cameras/front-left").json()["camera_height"] == 1.6
    ids = [c["id"] for c in app_client.get("/v1/cameras").json()["data"]]
    assert "front-left" in ids


@pytest.mark.parametrize("patch", [
    {"intrinsics": {**BODY["intrinsics"], "fx": 0.0}},
    {"intrinsics": {**BODY["intrinsics"], "fy": -5.0}},
    {"intrinsics": {**BODY["intrinsics"], "cx": math.nan}},
    {"intrinsics": {**BODY["intrinsics"], "width": 0}},
    {"camera_height": 0.0},
    {"camera_height": -1.0},
    {"camera_height": math.inf},
    {"mounting": {"normal": [0.0, 1.0, 0.0]}},
    {"mounting": {"pitch_deg": 5.0, "normal": [0.0, -1.0, 0.0]}},
    {"gamma_min": 1.0, "gamma_max": 0.5},
    {"unknown_field": 1},
    {"static_mask": []},
    {"static_mask": [[[0.0, 0.8], [1.0, 0.8]]]},
    {"static_mask": [[[0.0, 0.8], [1.0, 0.8], [1.0, 1.5]]]},
    {"static_mask": [[[0.0, 0.8], [1.0, 0.8], [1.0, math.nan]]]},
    {"static_mask": [[[0.0, 0.8, 0.1], [1.0, 0.8], [1.0, 1.0]]]},
    {"static_mask": [[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]] * 17},
    {"static_mask": [[[0.5, 0.5]] * 65]},
    {"static_mask": "bonnet"},
    {"static_mask": [[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]]},
])
def test_bad_camera_is_422_and_stores_nothing(app_client, patch):
    body = json.dumps({**BODY, **patch})  # allow_nan: NaN/inf go out as JSON extensions
    r = app_client.put("/v1/cameras/bad-cam", content=body, headers={"content-type": "application/json"})
    assert_error(r, 422, "validation_error")
    assert_error(app_client.get("/v1/cameras/bad-cam"), 404, "camera_not_found")


def test_a_static_mask_is_stored_with_the_camera(app_client):
    bonnet = [[[0.0, 0.8], [1.0, 0.8], [1.0, 1.0], [0.0, 1.0]], [[0.9, 0.0], [1.0, 0.0], [1.0, 0.1]]]
    r = app_client.put("/v1/cameras/masked", json={**BODY, "static_mask": bonnet})
    assert r.status_code == 201 and r.json()["static_mask"] == bonnet
    assert app_client.get("/v1/cameras/masked").json()["static_mask"] == bonnet
    assert app_client.put("/v1/cameras/masked", json=BODY).json()["static_mask"] is None  # a replace drops it


def test_the_static_mask_region_follows_the_field() -> None:
    """Never stale: a copy with another mask, an assignment, or a record built without validation
    reads its own field."""
    bonnet, logo = [[[0.0, 0.8], [1.0, 0.8], [1.0, 1.0], [0.0, 1.0]]], [[[0.0, 0.0], [0.1, 0.0], [0.1, 0.1]]]
    spec = CameraCreate.model_validate({**BODY, "static_mask": bonnet})
    assert spec.static_mask_region().to_lists() == bonnet
    assert spec.model_copy(update={"static_mask": logo}).static_mask_region().to_lists() == logo
    assert spec.model_copy(update={"static_mask": None}).static_mask_region() is None
    assert CameraCreate.model_construct(**{**BODY, "static_mask": logo}).static_mask_region().to_lists() == logo
    spec.static_mask = logo
    assert spec.static_mask_region().to_lists() == logo


def test_a_bad_static_mask_names_the_polygon_and_vertex_or_the_share(app_client):
    r = app_client.put("/v1/cameras/bad-mask", json={**BODY, "static_mask": [[[0.0, 0.8], [1.0, 0.8], [1.0, 1.5]]]})
    assert "static_mask.0.2.1" in assert_error(r, 422, "validation_error")["message"]
    r = app_client.put("/v1/cameras/bad-mask", json={**BODY, "static_mask": [[[0.0, 0.02], [1.0, 0.02], [1.0, 1.0], [0.0, 1.0]]]})
    assert "covers 98% of the image" in assert_error(r, 422, "validation_error")["message"]


def test_bad_camera_id(app_client):
    assert_error(app_client.put("/v1/cameras/bad%25id", json=BODY), 422, "invalid_camera_id")
    assert_error(app_client.put("/v1/cameras/-lead", json=BODY), 422, "invalid_camera_id")


def test_unknown_camera_404(app_client):
    assert_error(app_client.get("/v1/cameras/nope"), 404, "camera_not_found")
    assert_error(app_client.get("/v1/cameras/nope/production"), 404, "camera_not_found")


@pytest.mark.parametrize("pitch,roll", [(0.0, 0.0), (17.0, 0.0), (-3.0, 4.0)])
def test_mounting_normal_matches_models_convention(pitch, roll):
    ours = Mounting(pitch_deg=pitch, roll_deg=roll).reference_normal()
    ref = normal_from_pitch_roll(torch.tensor([pitch], dtype=torch.float64), torch.tensor([roll], dtype=torch.float64))
    assert ours == pytest.approx(ref[0].tolist(), abs=1e-12)
