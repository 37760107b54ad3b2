"""The scale-out engines on real servers: S3 blobs on moto (put-once, verified reads, the
read-through cache), numbered migrations on SQLite and PostgreSQL, and job claiming by
many threads at once on both database engines."""

from __future__ import annotations

import sqlite3
import threading
import time

import pytest

from gfm_service.schemas.cameras import CameraCreate
from gfm_service.services import jobs as job_states
from gfm_service.services.cameras import CameraService
from gfm_service.store import BlobCorrupt, BlobNotFound, DataStore, sha256_hex
from gfm_service.store.extras import MissingExtra, require
from gfm_service.store.schema import MIGRATIONS, SchemaTooNew, schema_version
from gfm_service.store.s3_blobs import S3BlobStore, parse_s3_url
from engines import client_module
from service_support import make_settings

CAMERA = {"intrinsics": {"fx": 100.0, "fy": 90.0, "cx": 63.5, "cy": 31.5, "width": 128, "height": 64},
          "camera_height": 1.5}


def _s3_store(s3_server, tmp_path) -> S3BlobStore:  # noqa: ANN001
    return S3BlobStore(s3_server.blob_url(), tmp_path / "cache", s3_server.endpoint, "us-east-1")


def test_s3_blobs_are_put_once_and_verified_on_every_read(s3_server, tmp_path):
    blobs = _s3_store(s3_server, tmp_path)
    ref = blobs.put(b"hello")
    assert ref.sha256 == sha256_hex(b"hello") and blobs.put(b"hello") == ref and blobs.get(ref.sha256) == b"hello"
    assert list(blobs.digests()) == [ref.sha256] and blobs.writable()
    # damage the object behind the store's back: every read notices, put never overwrites, restore does
    raw = client_module("boto3").client("s3", endpoint_url=s3_server.endpoint)
    raw.put_object(Bucket=blobs.bucket, Key=blobs._key(ref.sha256), Body=b"HELLO")
    with pytest.raises(BlobCorrupt):
        blobs.get(ref.sha256)
    blobs.put(b"hello")
    with pytest.raises(BlobCorrupt):
        blobs.get_verified(ref.sha256)
    blobs.restore(b"hello")
    assert blobs.get_verified(ref.sha256) == b"hello"
    with pytest.raises(BlobNotFound):
        blobs.get("0" * 64)
    with pytest.raises(ValueError):
        blobs.get("../../etc/passwd")


def test_s3_verified_path_is_a_checked_local_copy_of_a_live_object(s3_server, tmp_path):
    blobs = _s3_store(s3_server, tmp_path)
    ref = blobs.put(b"weights")
    path = blobs.verified_path(ref.sha256)
    assert path.read_bytes() == b"weights"
    path.write_bytes(b"tampered")  # the cached copy is re-checked and fetched again
    assert blobs.verified_path(ref.sha256).read_bytes() == b"weights"
    blobs.delete(ref.sha256)  # gone from the bucket: the cache does not keep it alive
    with pytest.raises(BlobNotFound):
        blobs.verified_path(ref.sha256)
    assert list(blobs.digests()) == []


def test_s3_read_through_cache_stays_within_its_bound_least_recently_used_first(s3_server, tmp_path):
    url = s3_server.blob_url()  # a fresh prefix per call
    blobs = S3BlobStore(url, tmp_path / "cache", s3_server.endpoint, "us-east-1", cache_bytes=2500)
    a, b, c = (blobs.put(bytes([k]) * 1000).sha256 for k in range(3))
    blobs.verified_path(a), blobs.verified_path(b), blobs.verified_path(a)  # b is now the least recent
    blobs.verified_path(c)  # 3000 bytes > 2500: b is dropped, a (used since) stays
    assert {p.name for p in (tmp_path / "cache").glob("??/??/*")} == {a, c}
    assert blobs.get(b) == bytes([1]) * 1000  # dropped from the cache only, not from the bucket
    # a replica restarting over a full cache trims it on the next download
    again = S3BlobStore(url, tmp_path / "cache", s3_server.endpoint, "us-east-1", cache_bytes=1500)
    assert again.verified_path(b).read_bytes() == bytes([1]) * 1000
    assert len(list((tmp_path / "cache").glob("??/??/*"))) == 1


def test_s3_url_and_missing_extra_messages():
    assert parse_s3_url("s3://bucket/a/b/") == ("bucket", "a/b") and parse_s3_url("s3://b") == ("b", "")
    with pytest.raises(ValueError):
        parse_s3_url("http://bucket/x")
    with pytest.raises(MissingExtra, match=r"\.\[scale\]"):
        require("no_such_module_gfm", "GFM_RUNNER=ray")


def _open(tmp_path, backend) -> DataStore:  # noqa: ANN001
    return DataStore.from_settings(make_settings(tmp_path, backend))


def test_migrations_are_numbered_recorded_and_applied_once(tmp_path, backend):
    store = _open(tmp_path, backend)
    rows = store.db.query("SELECT version, description FROM schema_version ORDER BY version")
    assert [(r[0], r[1]) for r in rows] == [(m.version, m.description) for m in MIGRATIONS]
    assert {"lease_s", "lease_expires_at"} <= store.db.columns("jobs")
    again = _open(tmp_path, backend)  # reopening applies nothing twice
    assert schema_version(again.db) == MIGRATIONS[-1].version
    assert len(again.db.query("SELECT version FROM schema_version")) == len(MIGRATIONS)
    with store.db.transaction() as conn:  # a newer build migrated this database: refuse it
        conn.execute("INSERT INTO schema_version (version, description, applied) VALUES (?, ?, ?)",
                     (99, "from the future", time.time()))
    with pytest.raises(SchemaTooNew):
        _open(tmp_path, backend)


def test_the_blob_reference_step_backfills_the_rows_that_use_blobs(tmp_path, backend):
    """Steps 4 and 5 on a database of step 3 (made here by undoing them on a fresh one): every
    buffered frame, every clip's frames (once each) and every live version's weights are referenced,
    and those blobs recorded, their sizes unknown until the sweep lists the store."""
    store = _open(tmp_path, backend)
    CameraService(store.db).put("c", CameraCreate.model_validate(CAMERA))
    with store.db.transaction() as conn:
        for table in ("blob_refs", "blobs", "leases"):
            conn.execute(f"DROP TABLE {table}")
        conn.execute("DELETE FROM schema_version WHERE version >= 4")
        conn.execute("INSERT INTO stream_frames (camera_id, sha256, width, height, created) VALUES ('c', 'f1', 4, 2, 1)")
        conn.execute("INSERT INTO clips (camera_id, sha256, size, n_frames, moving_triplets, width, height, frames,"
                     " created) VALUES ('c', 's', 1, 3, 1, 4, 2, '[\"f1\", \"c2\", \"c2\"]', 1)")
        for sha, deleted in (("w1", 0), ("w2", 1)):
            conn.execute("INSERT INTO model_versions (clip_ids, source, config, provenance, status, sha256, size,"
                         " created, deleted) VALUES ('[]', 'base', '{}', '{}', 'accepted', ?, 1, 1, ?)", (sha, deleted))
    again = _open(tmp_path, backend)
    assert schema_version(again.db) == MIGRATIONS[-1].version
    refs = sorted((r["kind"], r["sha256"]) for r in again.db.query("SELECT kind, sha256 FROM blob_refs"))
    assert refs == [("clip", "c2"), ("clip", "f1"), ("frame", "f1"), ("version", "w1")]
    assert {r["sha256"]: r["size"] for r in again.db.query("SELECT sha256, size FROM blobs")} == dict.fromkeys(
        ("c2", "f1", "w1"))


def test_sqlite_data_dir_from_before_schema_version_is_upgraded(tmp_path):
    """A data dir of an old release (no schema_version, jobs without lease columns) opens,
    gains the columns and keeps its rows."""
    conn = sqlite3.connect(tmp_path / "gfm.sqlite3")
    conn.executescript("CREATE TABLE cameras (id TEXT PRIMARY KEY, spec TEXT NOT NULL, created REAL NOT NULL,"
                       " updated REAL NOT NULL);"
                       "CREATE TABLE jobs (id INTEGER PRIMARY KEY AUTOINCREMENT, camera_id TEXT NOT NULL, spec TEXT NOT"
                       " NULL, state TEXT NOT NULL, step INTEGER NOT NULL DEFAULT 0, total INTEGER NOT NULL, terms TEXT,"
                       " steps_per_s REAL, eta_s REAL, gate TEXT, version_id INTEGER, error TEXT, retry_of INTEGER,"
                       " cancel_requested INTEGER NOT NULL DEFAULT 0, run_token TEXT, created REAL NOT NULL,"
                       " started REAL, finished REAL, updated REAL NOT NULL);"
                       "INSERT INTO cameras VALUES ('old', '{}', 1, 1);")
    conn.close()
    store = DataStore.open(tmp_path)
    assert {"lease_s", "lease_expires_at"} <= store.db.columns("jobs")
    assert store.db.query_one("SELECT id FROM cameras")["id"] == "old"
    assert schema_version(store.db) == MIGRATIONS[-1].version


def test_concurrent_claims_take_each_job_exactly_once(tmp_path, backend):
    store = _open(tmp_path, backend)
    CameraService(store.db).put("c", CameraCreate.model_validate(CAMERA))
    now = time.time()
    with store.db.transaction() as conn:
        for _ in range(24):
            conn.execute("INSERT INTO jobs (camera_id, spec, state, total, created, updated) VALUES (?,?,?,?,?,?)",
                         ("c", "{}", "queued", 1, now, now))
    claimed: list[int] = []
    lock = threading.Lock()

    def claimer() -> None:
        while (got := job_states.claim_next(store.db, 30.0)) is not None:
            with lock:
                claimed.append(got[0])

    threads = [threading.Thread(target=claimer) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == list(range(1, 25))


def test_claims_are_bounded_per_camera(tmp_path, backend):
    store = _open(tmp_path, backend)
    cams = CameraService(store.db)
    for cam in ("a", "b"):
        cams.put(cam, CameraCreate.model_validate(CAMERA))
    now = time.time()
    with store.db.transaction() as conn:
        for cam in ("a", "a", "a", "b"):
            conn.execute("INSERT INTO jobs (camera_id, spec, state, total, created, updated) VALUES (?,?,?,?,?,?)",
                         (cam, "{}", "queued", 1, now, now))
    first, second, third = (job_states.claim_next(store.db, 30.0, max_per_camera=1) for _ in range(3))
    assert (first[0], second[0], third) == (1, 4, None)  # camera a's 2nd and 3rd wait for its 1st
