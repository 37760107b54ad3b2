"""``GET /v1/models/{version}/heldout``: an adapted version's held-out frames through its
parent and through it, from the one prediction pipeline (the same maps ``POST /v1/infer``
gives for that frame and version)."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest

from gfm_service.schemas.models import Provenance
from gfm_service.services.heldout import MAX_FRAMES
from gfm_service.services.registry import NewVersion
from service_support import H, W, assert_error, png, zip_bytes


def _npy(encoded: dict) -> np.ndarray:
    return np.load(io.BytesIO(base64.b64decode(encoded["npy_b64"])), allow_pickle=False)


@pytest.fixture(scope="module")
def adapted(app_client, camera, synthetic_clip) -> tuple[int, int]:
    """A clip, and an 'adapted' version of it whose provenance names held-out frames (the
    base's own weights: the job that would make one is tested in the worker's tests)."""
    r = app_client.post("/v1/clips", files={"file": ("c.zip", zip_bytes(synthetic_clip.images, synthetic_clip.poses))},
                        data={"camera_id": camera})
    assert r.status_code == 201, r.text
    clip_id = r.json()["clip"]["id"]
    registry = app_client.app.state.ctx.registry
    _, weights = registry.verified_weights(1)
    held = [{"clip_id": clip_id, "frame": i} for i in (6, 5, 4, 3, 2)]
    v = registry.register(weights, NewVersion(source="adaptation", status="accepted", config={}, parent_id=1,
                                              camera_id=camera, clip_ids=(clip_id,),
                                              provenance=Provenance(source="adaptation", heldout_frames=held)))
    plain = registry.register(weights, NewVersion(source="adaptation", status="rejected", config={}, parent_id=1,
                                                        camera_id=camera, provenance=Provenance(source="adaptation")))
    return v.id, plain.id


def test_parent_and_candidate_on_the_heldout_frames(app_client, camera, adapted, synthetic_clip):
    version, _ = adapted
    out = app_client.get(f"/v1/models/{version}/heldout").json()
    assert (out["version_id"], out["parent_id"], out["camera_id"], out["width"], out["height"]) == (version, 1, camera, W, H)
    assert [f["frame"] for f in out["frames"]] == [6, 5, 4, 3][:MAX_FRAMES]
    first = out["frames"][0]
    image = base64.b64decode(first["image_png_b64"])
    assert image.startswith(b"\x89PNG")
    for who in ("parent", "candidate"):
        assert {k: _npy(first[who][k]).shape for k in ("gamma", "depth", "height", "valid")} == {
            k: (H, W) for k in ("gamma", "depth", "height", "valid")}
    # same weights on both sides: the same maps; and the maps POST /v1/infer gives for that frame
    np.testing.assert_array_equal(_npy(first["parent"]["gamma"]), _npy(first["candidate"]["gamma"]))
    r = app_client.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[6]))},
                        data={"camera_id": camera, "version": str(version)})
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(_npy(first["candidate"]["gamma"]), _npy(r.json()["maps"]["gamma"]), atol=1e-6)
    assert app_client.get(f"/v1/models/{version}/heldout").json() == out  # immutable: kept, not re-rendered


def test_a_new_static_mask_renders_again_with_it(app_client, camera, adapted, synthetic_clip):
    version, _ = adapted
    before = app_client.get(f"/v1/models/{version}/heldout").json()["frames"][0]
    body = synthetic_clip.camera_body()
    bonnet = [[[0.0, 0.75], [1.0, 0.75], [1.0, 1.0], [0.0, 1.0]]]
    assert app_client.put(f"/v1/cameras/{camera}", json={**body, "static_mask": bonnet}).status_code == 200
    try:
        after = app_client.get(f"/v1/models/{version}/heldout").json()["frames"][0]
    finally:
        assert app_client.put(f"/v1/cameras/{camera}", json=body).status_code == 200
    rows = (np.arange(H) + 0.5) / H >= 0.75
    for who in ("parent", "candidate"):
        valid_before, valid_after = _npy(before[who]["valid"]), _npy(after[who]["valid"])
        assert valid_before[rows].any() and not valid_after[rows].any()
        np.testing.assert_array_equal(valid_after[~rows], valid_before[~rows])
    assert app_client.get(f"/v1/models/{version}/heldout").json()["frames"][0] == before  # the record as it was


def test_versions_without_heldout_frames(app_client, adapted):
    _, plain = adapted
    assert "only adapted versions" in assert_error(app_client.get("/v1/models/1/heldout"), 409, "no_heldout_frames")["message"]
    assert_error(app_client.get(f"/v1/models/{plain}/heldout"), 409, "no_heldout_frames")
    assert_error(app_client.get("/v1/models/999/heldout"), 404)
