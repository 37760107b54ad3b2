"""The repositories on both engines, called directly: round trips, ordering, the conditional
writes that say False when a row is not in the expected state, pointer history, and the
statements that take the caller's transaction committing or rolling back with it."""

from __future__ import annotations

import pytest

from gfm_service.schemas.models import GateReport, Provenance
from gfm_service.store import Database, DataStore, loads
from gfm_service.store.repositories import (
    BlobRepository,
    BlobSwept,
    CameraRepository,
    ClipRepository,
    JobRepository,
    LeaseRepository,
    NewVersion,
    StreamRepository,
    VersionRepository,
)
from gfm_service.store.repositories.blobs import drop_refs
from gfm_service.store.repositories.jobs import DEFAULT_LEASE_S
from backends import BOTH
from service_support import make_settings

pytestmark = BOTH

SPEC = {"intrinsics": {"fx": 100.0, "width": 128}, "camera_height": 1.5}


DIGESTS = ["d1", "d2", "d3", "dx", *(f"f{i}" for i in range(5)), *(c * 64 for c in "0bmtcxy123")]
"""The blob digests the tests' rows name (a row may only name a blob asserted before it)."""


@pytest.fixture
def db(tmp_path, backend) -> Database:  # noqa: ANN001
    """An empty, migrated database with cameras ``a`` and ``b`` and the blobs :data:`DIGESTS`
    asserted, as a writer asserts its blobs before it inserts the rows that use them."""
    database = DataStore.from_settings(make_settings(tmp_path, backend)).db
    with database.transaction() as conn:
        for cam in ("b", "a"):
            CameraRepository(database).put(conn, cam, SPEC, 1.0)
    BlobRepository(database).assert_blobs(dict.fromkeys(DIGESTS, 10), 1.0)
    return database


class Boom(Exception):
    pass


# --- cameras ----------------------------------------------------------------------------

def test_cameras_put_get_list(db: Database):
    cams = CameraRepository(db)
    assert [r["id"] for r in cams.list()] == ["a", "b"]  # by id, not by insertion
    with db.transaction() as conn:
        assert cams.put(conn, "c", SPEC, 10.0) is True
    with db.transaction() as conn:
        assert cams.put(conn, "c", {**SPEC, "camera_height": 2.0}, 20.0) is False  # replaced
    row = cams.get("c")
    assert (row["created"], row["updated"], row["version_id"]) == (10.0, 20.0, None)
    assert loads(cams.spec("c"))["camera_height"] == 2.0 and loads(row["spec"]) == loads(cams.spec("c"))
    assert cams.exists("c") and not cams.exists("zz")
    assert cams.spec("zz") is None and cams.get("zz") is None


def test_camera_rows_carry_their_production_version(db: Database):
    versions = VersionRepository(db)
    with db.transaction() as conn:
        v = versions.insert(conn, "0" * 64, 4, NewVersion(source="base", status="accepted", config={},
                                                          provenance=Provenance()))
        versions.move_pointer(conn, "b", v, "promote")
    assert [(r["id"], r["version_id"]) for r in CameraRepository(db).list()] == [("a", None), ("b", v)]
    assert CameraRepository(db).get("b")["version_id"] == v


# --- clips ------------------------------------------------------------------------------

def test_clips_round_trip_and_blob_references(db: Database):
    clips = ClipRepository(db)
    with db.transaction() as conn:
        first = clips.insert(conn, "a", sha256="s1", size=10, moving_triplets=3, width=4, height=2,
                             frames=["d1", "d2"], poses=[[[1.0]], [[2.0]]], timestamps=None, created=5.0)
        second = clips.insert(conn, "b", sha256="s2", size=0, moving_triplets=1, width=4, height=2,
                              frames=["d2", "d3"], poses=None, timestamps=[0.5, None], created=6.0)
    assert second > first
    row = clips.get(first)
    assert (row["camera_id"], row["sha256"], row["size"], row["n_frames"], row["moving_triplets"]) == ("a", "s1", 10, 2, 3)
    assert loads(row["frames"]) == ["d1", "d2"] and loads(row["poses"]) == [[[1.0]], [[2.0]]]
    assert row["timestamps"] is None
    other = clips.get(second)
    assert other["poses"] is None and loads(other["timestamps"]) == [0.5, None]
    assert clips.get(second + 1) is None
    blobs = BlobRepository(db)
    assert blobs.referenced("d3") and blobs.referenced("d1")
    assert not blobs.referenced("d")  # a whole digest, not a prefix of one


def test_a_clip_inserted_in_a_failed_transaction_is_not_kept(db: Database):
    clips = ClipRepository(db)
    with pytest.raises(Boom), db.transaction() as conn:
        clips.insert(conn, "a", sha256="s", size=1, moving_triplets=1, width=1, height=1, frames=["dx"],
                     poses=None, timestamps=None, created=1.0)
        raise Boom
    assert not BlobRepository(db).referenced("dx")


# --- streams ----------------------------------------------------------------------------

def test_stream_buffer_append_evict_and_arrivals(db: Database):
    streams = StreamRepository(db)
    assert streams.arrived_since_snapshot("a") == 0 and streams.frames("a") == []
    ids = []
    for i in range(5):
        with db.transaction() as conn:
            ids.append(streams.append(conn, "a", timestamp=float(i), pose=[[float(i)]] if i % 2 else None,
                                      sha256=f"f{i}", width=4, height=2, created=100.0 + i))
    with db.transaction() as conn:
        streams.append(conn, "b", timestamp=None, pose=None, sha256="f0", width=4, height=2, created=1.0)
    assert ids == sorted(ids) and streams.arrived_since_snapshot("a") == 5 and streams.arrived_since_snapshot("b") == 1
    with db.transaction() as conn:
        assert streams.evict(conn, "a", 3, 200.0) == ids[:2]  # the oldest two of camera a only
        assert streams.length(conn, "a") == 3 and streams.length(conn, "b") == 1
        assert streams.evict(conn, "a", 3, 200.0) == []
    assert [r["id"] for r in streams.frames("a")] == ids[2:]  # oldest first
    assert streams.frame(ids[0]) is None
    kept = streams.frame(ids[3])
    assert (kept["camera_id"], kept["timestamp"], loads(kept["pose"]), kept["sha256"]) == ("a", 3.0, [[3.0]], "f3")
    assert streams.frame(ids[2])["pose"] is None
    blobs = BlobRepository(db)
    assert blobs.referenced("f0") and not blobs.referenced("f1")  # camera b still holds f0
    with db.transaction() as conn:  # f1 lost its last reference at 200: its grace period runs from there
        assert "f1" not in blobs.expired(conn, 200.0, 100) and "f1" in blobs.expired(conn, 200.5, 100)
        assert "f0" not in blobs.expired(conn, 1e9, 100)  # still referenced
    assert streams.arrived_since_snapshot("a") == 5  # eviction does not change arrivals
    with db.transaction() as conn:
        streams.reset_arrivals(conn, "a")
    assert streams.arrived_since_snapshot("a") == 0 and streams.arrived_since_snapshot("b") == 1


# --- blobs, references, leases --------------------------------------------------------

def test_a_row_can_only_reference_an_asserted_blob(db: Database):
    """A blob that was never asserted, or was swept since, cannot be referenced: the row's
    transaction rolls back instead of naming bytes that may be gone."""
    with pytest.raises(BlobSwept), db.transaction() as conn:
        StreamRepository(db).append(conn, "a", timestamp=None, pose=None, sha256="e" * 64, width=4, height=2,
                                    created=5.0)
    assert StreamRepository(db).frames("a") == [] and not BlobRepository(db).referenced("e" * 64)


def test_expired_blobs_are_unreferenced_and_untouched_since_the_cutoff(db: Database):
    blobs, clips = BlobRepository(db), ClipRepository(db)
    with db.transaction() as conn:
        clip = clips.insert(conn, "a", sha256="s", size=1, moving_triplets=1, width=1, height=1,
                            frames=["d1", "d1", "d2"], poses=None, timestamps=None, created=10.0)
    blobs.assert_blobs({"dx": 10}, 20.0)  # re-asserted by a writer at 20
    with db.transaction() as conn:
        expired = blobs.expired(conn, 15.0, 100)
        assert "d1" not in expired and "d2" not in expired  # referenced (and touched at 10)
        assert "dx" not in expired and "d3" in expired  # touched at 20 / only at 1
        assert len(blobs.expired(conn, 15.0, 2)) == 2  # at most the limit
        assert blobs.adopt(conn, [("d3", 10), ("new1", 7)], 30.0) == 1  # only the unknown one
        blobs.forget(conn, ["d3"])
        assert "d3" not in blobs.expired(conn, 1e9, 100) and "new1" in blobs.expired(conn, 31.0, 100)
    with db.transaction() as conn:
        drop_refs(conn, "clip", [clip], 40.0)
        assert {"d1", "d2"} <= set(blobs.expired(conn, 40.5, 100)) and "d1" not in blobs.expired(conn, 40.0, 100)


def test_a_lease_has_one_holder_until_it_expires(db: Database):
    leases = LeaseRepository(db)
    with db.transaction() as conn:
        assert leases.acquire(conn, "sweep", "r1", 10.0, 100.0)
        assert not leases.acquire(conn, "sweep", "r2", 10.0, 105.0)  # r1's until 110
        assert leases.acquire(conn, "sweep", "r1", 10.0, 105.0)  # renewed: until 115
        assert not leases.acquire(conn, "sweep", "r2", 10.0, 114.0)
        assert leases.acquire(conn, "sweep", "r2", 10.0, 115.5)  # expired: taken over
        assert leases.acquire(conn, "other", "r1", 10.0, 115.5)  # leases are by name
        leases.release(conn, "sweep", "r1")  # not r1's any more: nothing happens
        assert not leases.acquire(conn, "sweep", "r1", 10.0, 116.0)
        leases.release(conn, "sweep", "r2")
        assert leases.acquire(conn, "sweep", "r1", 10.0, 116.0)


# --- jobs -------------------------------------------------------------------------------

def _enqueue(db: Database, camera_id: str = "a", source: str = "clips", now: float = 1.0) -> int:
    with db.transaction() as conn:
        return JobRepository(db).insert(conn, camera_id, {"source": source, "steps": 3}, 3, None, now)


def _claim(db: Database, token: str, lease_s: float = 30.0, now: float = 100.0) -> int | None:
    jobs = JobRepository(db)
    with db.transaction() as conn:
        job_id = jobs.next_queued(conn)
        return job_id if job_id is not None and jobs.claim(conn, job_id, token, lease_s, now) else None


def test_jobs_insert_read_list_and_cancel(db: Database):
    jobs = JobRepository(db)
    first, second, third = _enqueue(db, "a"), _enqueue(db, "b"), _enqueue(db, "a")
    row = jobs.get(first)
    assert (row["state"], row["total"], row["step"], row["retry_of"], row["cancel_requested"]) == ("queued", 3, 0, None, 0)
    assert loads(row["spec"]) == {"source": "clips", "steps": 3} and jobs.get(third + 1) is None
    with db.transaction() as conn:
        retry = jobs.insert(conn, "a", {}, 1, first, 2.0)
        assert jobs.count_active(conn) == 4 and jobs.state(conn, retry) == "queued" and jobs.state(conn, 999) is None
    assert jobs.get(retry)["retry_of"] == first
    assert [r["id"] for r in jobs.list()] == [first, second, third, retry]
    assert [r["id"] for r in jobs.list(camera_id="a")] == [first, third, retry]
    with db.transaction() as conn:
        jobs.cancel_queued(conn, first, 5.0)
        jobs.request_cancel(conn, second, 5.0)
    assert [r["id"] for r in jobs.list(state="cancelled")] == [first] and jobs.get(first)["finished"] == 5.0
    assert [r["id"] for r in jobs.list(camera_id="b", state="queued")] == [second]
    assert jobs.run_state(second)["cancel_requested"] == 1 and jobs.run_state(999) is None
    assert jobs.count_active() == 3 and jobs.counts() == {"queued": 3, "cancelled": 1}
    assert jobs.camera_has_active("b")
    with db.transaction() as conn:
        jobs.cancel_queued(conn, second, 6.0)
    assert not jobs.camera_has_active("b")


def test_claims_take_the_oldest_queued_job_once_and_respect_the_camera_bound(db: Database):
    jobs = JobRepository(db)
    a1, a2, b1 = _enqueue(db, "a"), _enqueue(db, "a"), _enqueue(db, "b")
    assert _claim(db, "t1", lease_s=10.0, now=100.0) == a1
    row = jobs.get(a1)
    assert (row["state"], row["run_token"], row["started"], row["lease_s"], row["lease_expires_at"]) == \
        ("running", "t1", 100.0, 10.0, 110.0)
    with db.transaction() as conn:
        assert jobs.claim(conn, a1, "t2", 10.0, 101.0) is False  # no longer queued
        assert jobs.next_queued(conn) == a2
        assert jobs.next_queued(conn, max_per_camera=1) == b1  # camera a already runs one
        assert jobs.next_queued(conn, max_per_camera=2) == a2
    assert jobs.get(a1)["run_token"] == "t1" and jobs.running_steps_per_s() == 0.0


def test_run_writes_are_conditional_on_the_token_and_running(db: Database):
    jobs = JobRepository(db)
    job = _enqueue(db)
    with db.transaction() as conn:
        assert not jobs.report_progress(conn, job, "t", step=1, terms={"photo": 0.5}, steps_per_s=2.0, eta_s=1.0, now=1.0)
    _claim(db, "t", lease_s=10.0, now=100.0)
    with db.transaction() as conn:
        assert not jobs.report_progress(conn, job, "other", step=1, terms={}, steps_per_s=2.0, eta_s=1.0, now=101.0)
        assert jobs.report_progress(conn, job, "t", step=2, terms={"photo": 0.5}, steps_per_s=4.0, eta_s=0.5, now=102.0)
    row = jobs.get(job)
    assert (row["step"], loads(row["terms"]), row["steps_per_s"], row["eta_s"], row["lease_expires_at"]) == \
        (2, {"photo": 0.5}, 4.0, 0.5, 112.0)
    assert jobs.running_steps_per_s() == 4.0
    with db.transaction() as conn:
        assert jobs.renew_lease(conn, job, "t", 200.0) and not jobs.renew_lease(conn, job, "other", 300.0)
        assert jobs.is_running(conn, job, "t") and not jobs.is_running(conn, job, "other")
    assert jobs.get(job)["lease_expires_at"] == 210.0
    gate = GateReport(passed=True)
    with db.transaction() as conn:
        assert not jobs.finish(conn, job, "other", "failed", error="x", gate=None, version_id=None, now=300.0)
        assert jobs.finish(conn, job, "t", "succeeded", error=None, gate=gate.model_dump(mode="json"), version_id=None,
                           now=301.0)
        assert not jobs.finish(conn, job, "t", "failed", error="late", gate=None, version_id=None, now=302.0)
        assert not jobs.is_running(conn, job, "t") and not jobs.renew_lease(conn, job, "t", 303.0)
    row = jobs.get(job)
    assert (row["state"], row["error"], row["finished"], row["eta_s"]) == ("succeeded", None, 301.0, 0)
    assert GateReport.model_validate(loads(row["gate"])) == gate


def test_a_row_without_a_lease_renews_by_the_default(db: Database):
    jobs = JobRepository(db)
    job = _enqueue(db)
    _claim(db, "t")
    with db.transaction() as conn:
        conn.execute("UPDATE jobs SET lease_s = NULL WHERE id = ?", (job,))  # a job claimed by an older release
        assert jobs.renew_lease(conn, job, "t", 50.0)
    assert jobs.get(job)["lease_expires_at"] == 50.0 + DEFAULT_LEASE_S


def test_expired_leases_are_found_and_interrupted_once(db: Database):
    jobs = JobRepository(db)
    stale, live, queued = _enqueue(db), _enqueue(db, "b"), _enqueue(db)
    assert _claim(db, "s", lease_s=10.0, now=100.0) == stale
    assert _claim(db, "l", lease_s=100.0, now=100.0) == live
    with db.transaction() as conn:
        assert jobs.expired(conn, 105.0) == []
        assert jobs.expired(conn, 150.0) == [stale]
        assert jobs.interrupt(conn, stale, 150.0) is True
        assert jobs.interrupt(conn, stale, 151.0) is False  # not running any more
        assert jobs.interrupt(conn, queued, 151.0) is False
    row = jobs.get(stale)
    assert (row["state"], row["run_token"], row["finished"]) == ("interrupted", None, 150.0)
    assert "lease expired" in row["error"]
    with db.transaction() as conn:
        conn.execute("UPDATE jobs SET error = 'kept' WHERE id = ?", (live,))
        assert jobs.interrupt(conn, live, 160.0)
    assert jobs.get(live)["error"] == "kept"  # an error already recorded stays


def test_stream_outcomes_are_the_final_states_of_stream_jobs_newest_first(db: Database):
    jobs = JobRepository(db)
    ids = {}
    for name, camera, source in [("ok", "a", "stream"), ("bad", "a", "stream"), ("clip", "a", "clips"),
                                 ("other_cam", "b", "stream"), ("cancelled", "a", "stream"), ("fail", "a", "stream")]:
        ids[name] = _enqueue(db, camera, source)
    finals = {"ok": "succeeded", "bad": "rejected", "clip": "failed", "other_cam": "failed", "cancelled": "cancelled",
              "fail": "failed"}
    with db.transaction() as conn:
        for name, state in finals.items():
            conn.execute("UPDATE jobs SET state = ? WHERE id = ?", (state, ids[name]))
    assert jobs.stream_outcomes("a", 64) == ["failed", "rejected", "succeeded"]
    assert jobs.stream_outcomes("a", 2) == ["failed", "rejected"]
    assert jobs.stream_outcomes("b", 64) == ["failed"]


# --- versions, pointers, history --------------------------------------------------------

def _meta(source: str = "adaptation", status: str = "accepted", camera: str | None = None, **kw) -> NewVersion:  # noqa: ANN003
    return NewVersion(source=source, status=status, config={"width": 128}, provenance=Provenance(note="n"),
                      camera_id=camera, **kw)


def test_versions_round_trip_list_and_base_lookups(db: Database):
    versions = VersionRepository(db)
    assert versions.newest_base() is None
    gate = GateReport(passed=False, reasons=["worse"])
    with db.transaction() as conn:
        base = versions.insert(conn, "b" * 64, 10, _meta("base"))
        mine = versions.insert(conn, "m" * 64, 11, _meta(camera="a", status="candidate", parent_id=base, clip_ids=(3, 4),
                                                          gate=gate, job_id=7))
        theirs = versions.insert(conn, "t" * 64, 12, _meta(camera="b"))
        base2 = versions.insert(conn, "c" * 64, 13, _meta("base"))
    assert base < mine < theirs < base2
    row = versions.get(mine)
    assert (row["parent_id"], row["camera_id"], row["source"], row["status"], row["sha256"], row["size"], row["job_id"]) \
        == (base, "a", "adaptation", "candidate", "m" * 64, 11, 7)
    assert loads(row["clip_ids"]) == [3, 4] and loads(row["config"]) == {"width": 128}
    assert loads(row["provenance"]) == Provenance(note="n").model_dump(mode="json", exclude_none=True)
    assert GateReport.model_validate(loads(row["gate"])) == gate and versions.get(base)["gate"] is None
    assert [r["id"] for r in versions.list()] == [base, mine, theirs, base2]
    assert [r["id"] for r in versions.list(camera_id="a")] == [base, mine, base2]  # its own and camera-less
    assert [r["id"] for r in versions.list(camera_id="a", status="candidate")] == [mine]
    assert versions.find_base("b" * 64)["id"] == base and versions.find_base("m" * 64) is None
    assert versions.newest_base()["id"] == base2
    with db.transaction() as conn:
        conn.execute("UPDATE model_versions SET deleted = 1 WHERE id = ?", (base2,))
    assert versions.get(base2) is None and versions.newest_base()["id"] == base
    assert versions.find_base("c" * 64) is None and base2 not in [r["id"] for r in versions.list()]


def test_status_changes_only_from_candidate(db: Database):
    versions = VersionRepository(db)
    with db.transaction() as conn:
        cand = versions.insert(conn, "x" * 64, 1, _meta(status="candidate"))
        accepted = versions.insert(conn, "y" * 64, 1, _meta())
    with db.transaction() as conn:
        assert versions.set_status(conn, cand, "rejected") is True
        assert versions.set_status(conn, cand, "accepted") is False
        assert versions.set_status(conn, accepted, "rejected") is False
        assert versions.set_status(conn, 999, "accepted") is False
    assert (versions.get(cand)["status"], versions.get(accepted)["status"]) == ("rejected", "accepted")


def test_pointer_moves_are_recorded_in_order_with_the_version_they_replace(db: Database):
    versions = VersionRepository(db)
    with db.transaction() as conn:
        v1, v2, v3 = (versions.insert(conn, c * 64, 1, _meta(camera="a")) for c in "123")
    assert versions.pointer("a") is None and versions.history("a") == []
    for target, action in [(v1, "promote"), (v2, "promote"), (v3, "promote"), (v2, "rollback")]:
        with db.transaction() as conn:
            versions.move_pointer(conn, "a", target, action)
    assert versions.pointer("a") == v2 and versions.pointer("b") is None
    history = [(r["version_id"], r["previous_version_id"], r["action"]) for r in versions.history("a")]
    assert history == [(v1, None, "promote"), (v2, v1, "promote"), (v3, v2, "promote"), (v2, v3, "rollback")]
    assert versions.history("b") == []


def test_pointer_statements_share_the_callers_transaction(db: Database):
    versions = VersionRepository(db)
    with db.transaction() as conn:
        v1 = versions.insert(conn, "1" * 64, 1, _meta(camera="a"))
        versions.move_pointer(conn, "a", v1, "promote")
        assert versions.pointer("a", conn) == v1  # the uncommitted move, seen inside its transaction
        assert [r["version_id"] for r in versions.history("a", conn)] == [v1]
    with pytest.raises(Boom), db.transaction() as conn:
        v2 = versions.insert(conn, "2" * 64, 1, _meta(camera="a"))
        versions.move_pointer(conn, "a", v2, "promote")
        raise Boom
    assert versions.pointer("a") == v1 and len(versions.history("a")) == 1  # all or nothing
    assert [r["id"] for r in versions.list()] == [v1]
