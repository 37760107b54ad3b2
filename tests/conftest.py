"""Fixtures shared by every test directory that talks to the service (tests/service,
tests/gfm_service): a rendered synthetic clip. This file also puts ``tests/`` on
``sys.path`` (pytest's rootdir-less conftest), so ``service_support`` and ``live_server``
import from any test directory.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import TypeVar

import pytest

from adaptation.synthetic.domains import render_clip
from engines import S3_ENV, EngineUnavailable, MotoServer, PostgresServer, RayHead, unavailable
from service_support import H, W, SyntheticClip

E = TypeVar("E", PostgresServer, MotoServer, RayHead)

# The service's CPU default exports each version to ONNX in a background thread (tens of
# seconds of a core each); service tests run on torch unless they ask for ONNX themselves
# (tests/gfm_service/test_onnx_serving.py). Subprocess servers inherit this.
os.environ.setdefault("GFM_RUNTIME", "torch")


@pytest.fixture(scope="session")
def synthetic_clip() -> SyntheticClip:
    """8 frames of the kitti-like domain at 128x64, with poses, intrinsics and mounting."""
    frames = render_clip("kitti-like", 8, seed=0, width=W, height=H)
    return SyntheticClip(
        images=[f.image for f in frames],
        poses=[f.pose.tolist() for f in frames],
        K=frames[0].K,
        camera_height=float(frames[0].camera_height),
        normal=[float(v) for v in frames[0].normal],
    )


def _engine(start: Callable[[], E]) -> Iterator[E]:
    """Start a real engine for the session; skip its tests with the reason when it cannot
    start here (CI sets ``GFM_TEST_REQUIRE_ENGINES=1``: then that is a failure)."""
    try:
        engine = start()
    except EngineUnavailable as e:
        unavailable(str(e))
    try:
        yield engine
    finally:
        engine.stop()


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PostgresServer]:
    """A real PostgreSQL for the session (Debian package, temp dir, unprivileged user)."""
    yield from _engine(lambda: PostgresServer().start())


@pytest.fixture(scope="session")
def s3_server() -> Iterator[MotoServer]:
    """moto's S3-compatible server for the session; its credentials go into the environment
    (boto3 in this process and in every worker process reads them there)."""
    with pytest.MonkeyPatch.context() as mp:
        for k, v in S3_ENV.items():
            mp.setenv(k, v)
        yield from _engine(lambda: MotoServer().start())


@pytest.fixture(scope="session")
def ray_head() -> Iterator[RayHead]:
    """A local Ray head with two worker slots (CPUs) for the session, token authentication on;
    the token file's path goes into the environment (``RayHead.env``), where this process's
    Ray runner and every replica started from it find it."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("RAY_AUTH_TOKEN", raising=False)
        for engine in _engine(lambda: RayHead(num_cpus=2).start()):
            for k, v in engine.env.items():
                mp.setenv(k, v)
            yield engine
