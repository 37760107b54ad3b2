"""POST /v1/infer: outputs and their closed-form consistency, formats, and every bad input."""

from __future__ import annotations

import base64
import io
import json

import cv2
import numpy as np
import pytest

from service_support import H, W, assert_error, check_closed_forms, png
from gfm_service.schemas.inference import META_HEADER
from gfm_service.services.encoding import decode_npy_b64
from models.visualize import INVALID_BGR


def _maps(body: dict) -> dict[str, np.ndarray]:
    return {k: decode_npy_b64(v["npy_b64"]) for k, v in body["maps"].items() if v is not None}


def test_infer_json_consistent_with_closed_forms(app_client, camera, synthetic_clip):
    r = app_client.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[0]))},
                        data={"camera_id": camera, "previews": "true"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model_version"] >= 1 and len(body["model_sha256"]) == 64
    assert body["model_trained"] is True  # the shipped base weights, and it says so
    assert (body["width"], body["height"]) == (W, H)
    assert abs(np.linalg.norm(body["normal"]) - 1) < 1e-4
    maps = _maps(body)
    assert {k: v.shape for k, v in maps.items()} == {k: (H, W) for k in ("gamma", "depth", "height", "valid")}
    assert maps["gamma"].dtype == np.float32 and maps["valid"].dtype == bool
    check_closed_forms(body, maps)
    assert base64.b64decode(body["previews"]["gamma"]).startswith(b"\x89PNG")
    assert set(body["timings"]) == {"decode_ms", "preprocess_ms", "forward_ms", "postprocess_ms", "total_ms"}


def test_infer_npz_and_input_size_with_inline_camera(app_client, synthetic_clip):
    img = np.repeat(np.repeat(synthetic_clip.images[0], 2, axis=0), 2, axis=1)  # 256x128 input
    K = synthetic_clip.K
    inline = {"fx": 2 * K[0, 0], "fy": 2 * K[1, 1], "cx": 2 * K[0, 2] + 0.5, "cy": 2 * K[1, 2] + 0.5,
              "width": 2 * W, "height": 2 * H, "camera_height": synthetic_clip.camera_height}
    r = app_client.post("/v1/infer", files={"image": ("f.png", png(img))},
                        data={**{k: str(v) for k, v in inline.items()}, "format": "npz", "output_size": "input",
                              "outputs": "gamma,depth,height,valid"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/octet-stream"
    meta = json.loads(r.headers[META_HEADER])
    assert (meta["width"], meta["height"]) == (2 * W, 2 * H)
    assert meta["intrinsics"]["fx"] == pytest.approx(inline["fx"])
    with np.load(io.BytesIO(r.content)) as z:
        maps = {k: z[k] for k in z.files}
    assert maps["depth"].shape == (2 * H, 2 * W)
    check_closed_forms(meta, maps)


@pytest.mark.parametrize("output_size", ["model", "input"])
def test_a_cameras_static_mask_is_not_valid(app_client, camera, synthetic_clip, output_size):
    bonnet = [[[0.0, 0.75], [1.0, 0.75], [1.0, 1.0], [0.0, 1.0]]]
    r = app_client.put("/v1/cameras/masked", json={**synthetic_clip.camera_body(), "static_mask": bonnet})
    assert r.status_code in (200, 201), r.text
    image = {"image": ("f.png", png(synthetic_clip.images[0]))}
    form = {"output_size": output_size, "previews": "true"}
    plain = app_client.post("/v1/infer", files=image, data={"camera_id": camera, **form}).json()
    body = app_client.post("/v1/infer", files=image, data={"camera_id": "masked", **form}).json()
    assert plain["static_mask_applied"] is False and body["static_mask_applied"] is True
    before, after = _maps(plain), _maps(body)
    rows = (np.arange(body["height"]) + 0.5) / body["height"] >= 0.75
    assert before["valid"][rows].any()  # the road under the bonnet would have had depth
    assert not after["valid"][rows].any() and np.isnan(after["depth"][rows]).all() and np.isnan(after["height"][rows]).all()
    np.testing.assert_array_equal(after["valid"][~rows], before["valid"][~rows])
    np.testing.assert_array_equal(after["depth"][~rows], before["depth"][~rows])
    np.testing.assert_array_equal(after["gamma"], before["gamma"])
    check_closed_forms(body, after)
    grey = [cv2.imdecode(np.frombuffer(base64.b64decode(b["previews"]["gamma"]), np.uint8), cv2.IMREAD_COLOR)
            for b in (plain, body)]
    assert (grey[1][rows] == INVALID_BGR).all() and not (grey[0][rows] == INVALID_BGR).all(axis=-1).all()
    np.testing.assert_array_equal(grey[1][~rows], grey[0][~rows])  # the picture greys the bonnet, nothing else


def test_infer_outputs_subset_and_explicit_version(app_client, camera, synthetic_clip):
    r = app_client.post("/v1/infer", files={"image": ("f.png", png(synthetic_clip.images[1]))},
                        data={"camera_id": camera, "outputs": "gamma", "version": "1"})
    assert r.status_code == 200
    assert r.json()["model_version"] == 1
    assert set(k for k, v in r.json()["maps"].items() if v) == {"gamma"}


def _post(client, image: bytes, **data):  # noqa: ANN001, ANN202
    return client.post("/v1/infer", files={"image": ("f", image)}, data={k: str(v) for k, v in data.items()})


def test_corrupt_and_unsupported_images(app_client, camera, synthetic_clip):
    good = png(synthetic_clip.images[0])
    assert_error(_post(app_client, good[:200], camera_id=camera), 422, "corrupt_image")
    assert_error(_post(app_client, b"GIF89a" + b"\0" * 100, camera_id=camera), 422, "unsupported_image")
    assert_error(_post(app_client, b"", camera_id=camera), 422, "empty_image")


def test_too_many_pixels_and_oversize_upload(app_client, camera):
    big = png(np.zeros((600, 600, 3), np.uint8))  # 360k pixels > the 300k limit of the fixture
    assert_error(_post(app_client, big, camera_id=camera), 422, "image_too_large")
    noise = np.random.default_rng(0).integers(0, 255, (1000, 1000, 3), dtype=np.uint8)
    assert_error(_post(app_client, png(noise), camera_id=camera), 413, "body_too_large")


def test_intrinsics_for_another_size(app_client, camera):
    assert_error(_post(app_client, png(np.zeros((32, 64, 3), np.uint8)), camera_id=camera), 422,
                 "intrinsics_size_mismatch")


@pytest.mark.parametrize("patch,code", [
    ({"fx": "nan"}, "invalid_intrinsics"),
    ({"fx": "0"}, "invalid_intrinsics"),
    ({"fy": "-3"}, "invalid_intrinsics"),
    ({"camera_height": "0"}, "invalid_camera_height"),
    ({"camera_height": "-1.5"}, "invalid_camera_height"),
    ({"camera_height": "nan"}, "invalid_camera_height"),
    ({"width": None}, "camera_required"),
])
def test_bad_inline_camera(app_client, synthetic_clip, patch, code):
    fields = {"fx": 100, "fy": 100, "cx": 64, "cy": 32, "width": W, "height": H, "camera_height": 1.5, **patch}
    fields = {k: v for k, v in fields.items() if v is not None}
    assert_error(_post(app_client, png(synthetic_clip.images[0]), **fields), 422, code)


def test_camera_missing_or_both(app_client, camera, synthetic_clip):
    img = png(synthetic_clip.images[0])
    assert_error(_post(app_client, img), 422, "camera_required")
    assert_error(_post(app_client, img, camera_id=camera, fx=100), 422, "camera_ambiguous")


def test_unknown_ids_404(app_client, camera, synthetic_clip):
    img = png(synthetic_clip.images[0])
    assert_error(_post(app_client, img, camera_id="ghost"), 404, "camera_not_found")
    assert_error(_post(app_client, img, camera_id=camera, version=999), 404, "version_not_found")


def test_bad_outputs_field(app_client, camera, synthetic_clip):
    assert_error(_post(app_client, png(synthetic_clip.images[0]), camera_id=camera, outputs="gamma,colour"), 422,
                 "invalid_outputs")
    assert_error(_post(app_client, png(synthetic_clip.images[0]), camera_id=camera, format="tiff"), 422,
                 "validation_error")
