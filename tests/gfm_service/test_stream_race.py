"""Frames posted concurrently to a real ``gfm serve`` (uvicorn, loopback) on both backends:
16 threads post 10 distinct PNG frames in rotation into a buffer of 8, 400 posts, 10 runs.
Each eviction used to check "does any row still hold this blob?" and delete the file while
another post was about to reference the same bytes (3 of 8 listed frames then answered 503
``blob_missing``); every listed frame must download and hash to its sha256."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest

from backends import Backend
from live_server import LiveServer
from service_support import png

RUNS, POSTS, THREADS, DISTINCT, BUFFER = 10, 400, 16, 10, 8


def _env(backend: Backend, data_dir) -> dict[str, str]:  # noqa: ANN001
    """The backend's store settings as the server's environment."""
    return {f"GFM_{k.upper()}": str(v) for k, v in backend.overrides(data_dir).items()}


@pytest.fixture(scope="module")
def server(tmp_path_factory, backend) -> Iterator[LiveServer]:  # noqa: ANN001
    data_dir = tmp_path_factory.mktemp("race") / "data"
    srv = LiveServer(data_dir, env={**_env(backend, data_dir), "GFM_STREAM_BUFFER_SIZE": str(BUFFER)}).start()
    yield srv
    srv.stop()


def _images(synthetic_clip, run: int) -> list[bytes]:  # noqa: ANN001
    """The run's 10 distinct PNGs, new bytes in every run (an earlier run's buffer, which keeps
    its frames, must not be what keeps this run's blobs)."""
    frames = [*synthetic_clip.images, *(np.flipud(img) for img in synthetic_clip.images)][:DISTINCT]
    marked = []
    for img in frames:
        img = img.copy()
        img[0, 0] = (run, run, run)
        marked.append(png(img))
    return marked


def test_concurrent_posts_never_lose_a_listed_frame(server, synthetic_clip):
    with httpx.Client(base_url=server.url, timeout=60.0,
                      limits=httpx.Limits(max_connections=THREADS, max_keepalive_connections=THREADS)) as client:
        for run in range(RUNS):
            images = _images(synthetic_clip, run)
            assert len({hashlib.sha256(b).hexdigest() for b in images}) == DISTINCT
            cam = f"race{run}"
            assert client.put(f"/v1/cameras/{cam}", json=synthetic_clip.camera_body()).status_code == 201

            def post(i: int) -> int:
                return client.post(f"/v1/cameras/{cam}/frames", files={"image": ("f.png", images[i % DISTINCT])},
                                   data={"timestamp": str(i)}).status_code

            with ThreadPoolExecutor(THREADS) as pool:
                statuses = list(pool.map(post, range(POSTS)))
            assert statuses == [201] * POSTS, {s: statuses.count(s) for s in set(statuses)}
            listed = client.get(f"/v1/cameras/{cam}/frames").json()
            assert listed["count"] == BUFFER
            broken = []
            for frame in listed["data"]:
                r = client.get(f"/v1/cameras/{cam}/frames/{frame['id']}/image")
                if r.status_code != 200 or hashlib.sha256(r.content).hexdigest() != frame["sha256"]:
                    broken.append((frame["id"], r.status_code))
            assert broken == [], f"run {run}: {len(broken)} of {BUFFER} listed frames do not download: {broken}"
