"""Fixtures of the service tests: the storage backend (parametrised), a TestClient per
module (the synthetic clip and the real engines are in ``tests/conftest.py``).

Models run at 128x64 (a settings override) and the base model is the shipped base weights
(the real model), so every app starts in a few seconds and no test downloads anything.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from backends import BACKENDS, Backend
from gfm_service.app import create_app
from service_support import SyntheticClip, make_settings


# The postgres-s3 run of every service test is part of the slow run (`-m slow`, which .ci/run
# runs): the default run stays within a few minutes on 2 cores. The store's own tests run on
# both engines in the default run too (tests/gfm_service/store).
BACKEND_PARAMS = ["sqlite", pytest.param("postgres-s3", marks=pytest.mark.slow)]


@pytest.fixture(scope="session", params=BACKEND_PARAMS)
def backend(request: pytest.FixtureRequest) -> Backend:
    """The storage backend a test runs on: every test that takes it (directly or through
    ``app_client``) runs on SQLite + local blobs and (slow run) on PostgreSQL + S3 (moto). A
    test can narrow it with ``@pytest.mark.parametrize("backend", [...], indirect=True)``."""
    if request.param == "sqlite":
        return Backend("sqlite")
    return Backend(request.param, pg=request.getfixturevalue("pg_server"), s3=request.getfixturevalue("s3_server"))


@pytest.fixture(scope="module")
def app_client(tmp_path_factory: pytest.TempPathFactory, backend: Backend) -> Iterator[TestClient]:
    """A module-wide app without the job runner (jobs stay queued), data dir in tmp."""
    settings = make_settings(tmp_path_factory.mktemp("gfm-data"), backend, max_upload_bytes=2_000_000,
                             max_image_pixels=300_000, max_clip_frames=12, max_queue_length=2)
    with TestClient(create_app(settings, start_runner=False)) as client:
        yield client


@pytest.fixture(scope="module")
def camera(app_client: TestClient, synthetic_clip: SyntheticClip) -> str:
    r = app_client.put("/v1/cameras/cam1", json=synthetic_clip.camera_body())
    assert r.status_code in (200, 201), r.text
    return "cam1"
