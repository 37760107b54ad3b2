"""Bounded answers: ``output_size=input`` maps over ``GFM_MAX_OUTPUT_PIXELS`` are refused before
the image is decoded, and a JSON answer carries maps only up to ``GFM_MAX_JSON_MAP_PIXELS``
(larger ones go as npz)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from gfm_service.app import create_app
from gfm_service.schemas.inference import META_HEADER
from service_support import assert_error, make_settings, png


def _inline(w: int, h: int) -> dict[str, str]:
    return {"fx": str(0.6 * w), "fy": str(0.6 * w), "cx": str(w / 2), "cy": str(h / 2), "width": str(w),
            "height": str(h), "camera_height": "1.65"}


def _post(client: TestClient, w: int, h: int, **form: str):  # noqa: ANN202
    image = png(np.full((h, w, 3), 90, np.uint8))  # flat: a few KB whatever its size
    return client.post("/v1/infer", files={"image": ("f.png", image)}, data={**_inline(w, h), **form})


def test_a_4096_square_frame_at_input_size_is_refused_before_decoding(tmp_path: Path) -> None:
    with TestClient(create_app(make_settings(tmp_path), start_runner=False)) as c:  # the default bounds
        r = _post(c, 4096, 4096, output_size="input", previews="true")
        body = assert_error(r, 422, "output_too_large")
        assert "GFM_MAX_OUTPUT_PIXELS" in body["message"]
        assert _post(c, 4096, 4096, format="npz").status_code == 200  # at the model's size it is answered


def test_json_carries_maps_up_to_its_bound_and_npz_beyond(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, max_output_pixels=20_000, max_json_map_pixels=10_000)
    with TestClient(create_app(settings, start_runner=False)) as c:
        assert_error(_post(c, 256, 128, output_size="input"), 422, "output_too_large")  # 32,768 > 20,000
        assert_error(_post(c, 160, 96, output_size="input"), 422, "json_too_large")  # 15,360 > 10,000
        r = _post(c, 160, 96, output_size="input", format="npz")
        assert r.status_code == 200, r.text
        assert np.load(io.BytesIO(r.content))["gamma"].shape == (96, 160)
        assert json.loads(r.headers[META_HEADER])["width"] == 160
        small = _post(c, 160, 96, previews="true")  # the model's own size (128x64 here) fits in JSON
        assert small.status_code == 200 and small.json()["maps"]["gamma"] and small.json()["previews"]["gamma"]
