"""End-to-end scale test: two ``gfm serve`` replicas on one PostgreSQL and one bucket, jobs on
a Ray head with two worker slots. Eight cameras post clips (with ``adapt=true``) at once
through both replicas; one replica is killed with SIGKILL while jobs run and is started
again; every camera ends with a succeeded job (interrupted ones retried), nothing written
before the kill is lost, and every blob in the bucket hashes to its name."""

from __future__ import annotations

import hashlib
import json
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from engines import client_module
from live_server import LiveServer
from service_support import zip_bytes

pytestmark = pytest.mark.slow

boto3 = client_module("boto3")  # skip (or, with GFM_TEST_REQUIRE_ENGINES=1, fail) without the engines' clients
psycopg = client_module("psycopg")

CAMERAS = [f"cam{i}" for i in range(8)]
RELAXED_ENV = {"GFM_GATE_PLANE_NORMAL_TOLERANCE_DEG": "90", "GFM_GATE_MAX_ROAD_GAMMA_GRADIENT": "1000000",
               "GFM_GATE_CANARY": "false"}


def _counts(db_url: str) -> dict[str, int]:
    with psycopg.connect(db_url) as conn:
        return {t: conn.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0]
                for t in ("cameras", "clips", "jobs", "model_versions", "production")}


def test_two_replicas_kill9_and_restart_lose_nothing(tmp_path, pg_server, s3_server, ray_head, synthetic_clip):
    db_url, blob_url = pg_server.create_database(), s3_server.blob_url()
    env = {"GFM_DATABASE_URL": db_url, "GFM_BLOB_URL": blob_url, "GFM_S3_ENDPOINT_URL": s3_server.endpoint,
           "GFM_S3_REGION": "us-east-1", "GFM_RUNNER": "ray", "GFM_RAY_ADDRESS": ray_head.address,
           "GFM_RAY_MAX_JOBS": "2", "GFM_MAX_QUEUE_LENGTH": "32", "GFM_JOB_LEASE_S": "4", **RELAXED_ENV}
    a = LiveServer(tmp_path / "a", env).start()
    b = LiveServer(tmp_path / "b", env).start()
    try:
        clip = zip_bytes(synthetic_clip.images, synthetic_clip.poses)

        def onboard(i: int) -> int:
            url = (a if i % 2 == 0 else b).url
            cam = CAMERAS[i]
            assert httpx.put(f"{url}/v1/cameras/{cam}", json=synthetic_clip.camera_body(), timeout=60).status_code == 201
            r = httpx.post(f"{url}/v1/clips", files={"file": ("c.zip", clip)},
                           data={"camera_id": cam, "adapt": "true", "steps": "20", "promote": "true"}, timeout=120)
            assert r.status_code == 201, r.text
            return r.json()["job_id"]

        with ThreadPoolExecutor(len(CAMERAS)) as pool:
            first_jobs = list(pool.map(onboard, range(len(CAMERAS))))
        deadline = time.monotonic() + 300
        while not any(j["state"] == "running" and j["step"] > 0
                      for j in httpx.get(f"{b.url}/v1/adaptations", timeout=30).json()["data"]):
            assert time.monotonic() < deadline, "no job started"
            time.sleep(0.2)
        before = _counts(db_url)
        a.kill9()  # mid-job: its Ray tasks die with it, their leases expire, B recovers them
        a.start()

        latest = dict(zip(CAMERAS, first_jobs))
        deadline = time.monotonic() + 900
        while True:
            jobs = {j["id"]: j for j in httpx.get(f"{b.url}/v1/adaptations", timeout=30).json()["data"]}
            states = {cam: jobs[latest[cam]]["state"] for cam in CAMERAS}
            for cam, state in states.items():
                if state in ("interrupted", "failed"):
                    r = httpx.post(f"{a.url}/v1/adaptations/{latest[cam]}/retry", timeout=30)
                    assert r.status_code == 202, r.text
                    latest[cam] = r.json()["id"]
            if all(s == "succeeded" for s in states.values()):
                break
            assert time.monotonic() < deadline, states
            time.sleep(0.5)

        after = _counts(db_url)
        assert after["cameras"] == before["cameras"] == len(CAMERAS)
        assert after["clips"] == before["clips"] == len(CAMERAS)
        assert after["jobs"] >= before["jobs"] and after["model_versions"] >= before["model_versions"]
        assert after["production"] == len(CAMERAS)  # every camera's accepted version was promoted
        for cam in CAMERAS:
            prod = httpx.get(f"{a.url}/v1/cameras/{cam}/production", timeout=30).json()
            assert prod["version"] == jobs[latest[cam]]["version_id"]

        s3 = boto3.client("s3", endpoint_url=s3_server.endpoint)
        bucket, prefix = blob_url[len("s3://"):].split("/", 1)
        keys = [o["Key"] for page in s3.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix + "/")
                for o in page.get("Contents", ())]
        blob_keys = [k for k in keys if "/.probe/" not in k]
        for key in blob_keys:
            body = s3.get_object(Bucket=bucket, Key=key)["Body"].read()
            assert hashlib.sha256(body).hexdigest() == key.rsplit("/", 1)[1]
        digests = {k.rsplit("/", 1)[1] for k in blob_keys}
        with psycopg.connect(db_url) as conn:
            referenced = {r[0] for r in conn.execute("SELECT sha256 FROM model_versions")}
            for (frames,) in conn.execute("SELECT frames FROM clips"):
                referenced |= set(json.loads(frames))
        assert referenced <= digests  # every version's weights and every clip frame is in the bucket
    finally:
        a.stop()
        b.stop()
