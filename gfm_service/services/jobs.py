"""Adaptation jobs: submission (with the queue limit), reads, cancel, retry, and the
state-machine writes the runner and the worker make.

States: ``queued -> running -> succeeded | rejected | failed | cancelled``; a job the
server lost (restart, kill -9) becomes ``interrupted``; ``interrupted``, ``failed`` and
``cancelled`` jobs can be re-run as a new job (``retry_of``). Worker writes are
conditional on the job's ``run_token``, so a stale worker cannot overwrite a job that
was since marked interrupted or re-claimed.

Leases: a claimed job carries ``lease_expires_at``; the server running it renews the lease
(:func:`heartbeat`, and every :func:`report_progress`). A ``running`` job whose lease has
expired is one no live server runs any more: :func:`recover_expired` (called at start-up and
periodically by every runner) marks exactly those ``interrupted``, so several servers can
share one data dir and none interrupts another's live job. :func:`complete_job` is the
worker's final write: register the version, set its status, promote, finish the job, in
one transaction that only commits while the job is still this token's and running.
"""

from __future__ import annotations

import dataclasses
import logging
import time
import uuid
from collections.abc import Callable
from typing import Any

from gfm_service.errors import BadInput, Conflict, NotFound, QueueFull
from gfm_service.schemas.adaptations import (
    RETRYABLE_STATES,
    TERMINAL_STATES,
    AdaptationCreate,
    DataSource,
    JobPublic,
    JobSpec,
    JobState,
    PoseMode,
)
from gfm_service.schemas.models import GateReport
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService, PreparedClip
from gfm_service.services.online import online_status
from gfm_service.services.registry import ModelRegistry, NewVersion
from gfm_service.services.streams import StreamService
from gfm_service.settings import Settings
from gfm_service.store import Database, DataStore, loads
from gfm_service.store.db import Connection
from gfm_service.store.repositories import JobRepository, VersionRepository
from gfm_service.store.repositories.jobs import DEFAULT_LEASE_S

log = logging.getLogger("gfm_service.jobs")

__all__ = ["JobService", "job_from_row", "claim_next", "report_progress", "heartbeat", "finish", "complete_job",
           "recover_expired", "cancel_requested", "finished_under", "job_counts", "DEFAULT_LEASE_S"]


class JobService:
    def __init__(self, db: Database, cameras: CameraService, clips: ClipService, streams: StreamService,
                 registry: ModelRegistry, settings: Settings) -> None:
        self.db = db
        self.cameras = cameras
        self.clips = clips
        self.streams = streams
        self.registry = registry
        self.settings = settings
        self.repo = JobRepository(db)

    def _resolve(self, req: AdaptationCreate) -> JobSpec:
        """The spec of a job on the stored clips ``req.clip_ids``."""
        assert req.camera_id is not None
        self.cameras.spec(req.camera_id)  # 404 if unknown
        poses_known = True
        moving = pixels = 0
        for cid in req.clip_ids:
            clip = self.clips.get(cid)
            if clip.camera_id != req.camera_id:
                raise BadInput(f"clip {cid} belongs to camera {clip.camera_id!r}, not {req.camera_id!r}",
                               code="clip_camera_mismatch")
            moving += clip.moving_triplets
            poses_known &= clip.has_poses
            pixels += clip.n_frames * clip.width * clip.height
        return self._spec(req, list(req.clip_ids), moving, poses_known, pixels)

    def _spec(self, req: AdaptationCreate, clip_ids: list[int], moving: int, poses_known: bool,
              pixels: int) -> JobSpec:
        """Every check of a job on clips with ``moving`` triplets and ``pixels`` decoded pixels in
        all (the clips themselves checked by the caller), and its resolved spec; raises before
        anything is stored."""
        assert req.camera_id is not None
        if pixels > self.settings.max_job_pixels:  # the worker holds every frame decoded, 3 bytes a pixel
            raise BadInput(f"clips: {pixels} decoded pixels (frames x width x height) exceed the limit of "
                           f"{self.settings.max_job_pixels} per job (GFM_MAX_JOB_PIXELS; a job holds its frames in "
                           "memory, 3 bytes a pixel): list fewer or shorter clips", code="job_too_large")
        if moving < 2:
            raise BadInput(f"clips: {moving} moving triplets in total; adaptation needs at least 2 "
                           "(training + held-out)", code="static_clip")
        if req.poses is PoseMode.given and not poses_known:
            raise BadInput("poses: 'given' but not every clip has poses", code="poses_missing")
        base = req.base_version if req.base_version is not None else self.registry.production_version(req.camera_id)
        version = self.registry.get(base)
        if version.camera_id is not None and version.camera_id != req.camera_id:
            raise BadInput(f"base_version {base} belongs to camera {version.camera_id!r}", code="version_camera_mismatch")
        steps = req.steps if req.steps is not None else self.settings.default_steps
        if steps > self.settings.max_steps:
            raise BadInput(f"steps: {steps} exceeds the limit of {self.settings.max_steps}", code="too_many_steps")
        return JobSpec(
            camera_id=req.camera_id, source=req.source, clip_ids=clip_ids,
            base_version=base, steps=steps, time_budget_s=req.time_budget_s,
            pose_mode=req.poses.resolve(poses_known),
            promote=req.promote, learning_rate=req.learning_rate or self.settings.learning_rate,
            seed=self.settings.seed_adaptation, adapt_mode=req.adapt_mode or self.settings.adapt_mode,
        )

    def _check_queue(self, conn: Connection | None = None) -> None:
        """429 when ``max_queue_length`` jobs are queued or running (inside ``conn``'s transaction when given)."""
        active = self.repo.count_active(conn)
        if active >= self.settings.max_queue_length:
            raise QueueFull(f"job queue is full ({active} of {self.settings.max_queue_length} queued or running)")

    def submit(self, req: AdaptationCreate) -> JobPublic:
        """Validate and enqueue; 429 when ``max_queue_length`` jobs are queued or running. A
        stream job's snapshot of the buffer is stored with the job, so a refused one stores nothing."""
        if req.retry_of is not None:
            old = self.get(req.retry_of)
            if old.state not in RETRYABLE_STATES:
                raise Conflict(f"job {old.id} is {old.state.value}; only interrupted, failed or cancelled jobs can be re-run",
                               code="job_not_retryable")
            return self._enqueue(old.spec, retry_of=old.id)
        self._check_queue()
        if req.source is DataSource.stream:
            assert req.camera_id is not None
            snapshot = self.streams.prepare_snapshot(req.camera_id)  # frozen: eviction cannot touch it
            spec = self._spec(req, [], snapshot.moving_triplets, snapshot.poses is not None,
                              len(snapshot.frames) * snapshot.width * snapshot.height)
            return self._enqueue(spec, new_clip=lambda conn: self.streams.store_snapshot(conn, snapshot))
        return self._enqueue(self._resolve(req))

    def submit_with_clip(self, clip: PreparedClip, steps: int | None, promote: bool) -> JobPublic:
        """Enqueue a job on a clip not stored yet (an upload with ``adapt=true``): every check of
        the job passes before the clip's blobs are stored, and its row goes in with the job's, so
        a refused upload stores nothing (a queue that fills in between rolls both rows back; the
        blobs, unreferenced, are swept after the grace period)."""
        self._check_queue()
        # the request such an upload makes, its clip id filled in once stored (the router checked steps)
        req = AdaptationCreate.model_construct(camera_id=clip.camera_id, steps=steps, promote=promote)
        spec = self._spec(req, [], clip.moving_triplets, clip.poses is not None,
                          len(clip.frames) * clip.width * clip.height)
        self.clips.put_frames(clip)
        return self._enqueue(spec, new_clip=lambda conn: self.clips.insert(conn, clip))

    def _enqueue(self, spec: JobSpec, retry_of: int | None = None,
                 new_clip: Callable[[Connection], int] | None = None) -> JobPublic:
        """Insert the job (and first the clip ``new_clip`` stores, which the job then names)
        in one transaction that re-checks the queue."""
        now = time.time()
        with self.db.transaction() as conn:
            self._check_queue(conn)
            if new_clip is not None:
                spec = spec.model_copy(update={"clip_ids": [new_clip(conn)]})
            job_id = self.repo.insert(conn, spec.camera_id, spec.model_dump(mode="json"), spec.steps, retry_of, now)
        return self.get(job_id)

    def retry(self, job_id: int) -> JobPublic:
        return self.submit(AdaptationCreate(retry_of=job_id))

    def get(self, job_id: int) -> JobPublic:
        row = self.repo.get(job_id)
        if row is None:
            raise NotFound(f"adaptation job {job_id} does not exist", code="job_not_found")
        return job_from_row(row)

    def list(self, camera_id: str | None = None, state: JobState | None = None) -> list[JobPublic]:
        return [job_from_row(r) for r in self.repo.list(camera_id, None if state is None else state.value)]

    def cancel(self, job_id: int) -> JobPublic:
        """Queued jobs are cancelled at once; running ones are asked to stop (the worker checks)."""
        now = time.time()
        with self.db.transaction() as conn:
            stored = self.repo.state(conn, job_id)
            if stored is None:
                raise NotFound(f"adaptation job {job_id} does not exist", code="job_not_found")
            state = JobState(stored)
            if state in TERMINAL_STATES:
                raise Conflict(f"job {job_id} is already {state.value}", code="job_finished")
            if state is JobState.queued:
                self.repo.cancel_queued(conn, job_id, now)
            else:
                self.repo.request_cancel(conn, job_id, now)
        return self.get(job_id)

    def maybe_start_online(self, camera_id: str) -> int | None:
        """Start a stream job when the camera's online cadence (after back-off,
        :mod:`gfm_service.services.online`) is due and none is active. The job starts from
        the camera's production version and promotes only what the gate accepts."""
        every = self.cameras.spec(camera_id).online_adaptation_every
        if every <= 0:
            return None
        status = online_status(self.db, camera_id, every, self.streams.frames_since_snapshot(camera_id))
        if status.frames_since_snapshot < status.effective_every:
            return None
        if self.repo.camera_has_active(camera_id):
            return None
        try:
            job = self.submit(AdaptationCreate(camera_id=camera_id, source=DataSource.stream, promote=True))
        except (BadInput, QueueFull) as e:
            log.info("online adaptation not started", extra={"camera_id": camera_id, "reason": e.message})
            return None
        return job.id


def job_from_row(row: Any) -> JobPublic:
    return JobPublic(
        id=row["id"], camera_id=row["camera_id"], state=JobState(row["state"]), step=row["step"], total=row["total"],
        terms=loads(row["terms"]), steps_per_s=row["steps_per_s"], eta_s=row["eta_s"], gate=loads(row["gate"]),
        version_id=row["version_id"], error=row["error"], retry_of=row["retry_of"],
        spec=JobSpec.model_validate(loads(row["spec"])), created=row["created"], started=row["started"],
        finished=row["finished"],
    )


# --- state-machine writes shared by the runner (API process) and the worker ------------

def claim_next(db: Database, lease_s: float = DEFAULT_LEASE_S,
               max_per_camera: int | None = None) -> tuple[int, str] | None:
    """Move the oldest queued job to ``running`` with a fresh run token and a lease of
    ``lease_s`` seconds (renewed by :func:`heartbeat` / :func:`report_progress`).

    With ``max_per_camera``, jobs of a camera that already runs that many are passed over
    (fairness when many run at once). Safe with many replicas claiming at the same time:
    the claim runs under the database's write lock, and the update is conditional on the
    job still being queued, so a job is claimed exactly once.
    """
    token = uuid.uuid4().hex
    now = time.time()
    jobs = JobRepository(db)
    with db.transaction() as conn:
        job_id = jobs.next_queued(conn, max_per_camera)
        if job_id is None or not jobs.claim(conn, job_id, token, lease_s, now):
            return None
    return job_id, token


def report_progress(db: Database, job_id: int, token: str, step: int, terms: dict[str, float],
                    steps_per_s: float, eta_s: float | None) -> bool:
    """Write progress and renew the lease; False when the job is no longer this worker's (stop then)."""
    now = time.time()
    with db.transaction() as conn:
        return JobRepository(db).report_progress(conn, job_id, token, step=step, terms=terms, steps_per_s=steps_per_s,
                                                 eta_s=eta_s, now=now)


def heartbeat(db: Database, job_id: int, token: str) -> bool:
    """Renew a running job's lease; False when the job is no longer this token's."""
    now = time.time()
    with db.transaction() as conn:
        return JobRepository(db).renew_lease(conn, job_id, token, now)


def recover_expired(db: Database, now: float | None = None) -> list[int]:
    """Mark ``interrupted`` the running jobs whose lease has expired (their server is gone).

    Jobs with a live lease (another server's, on the same data dir) and queued jobs are left
    alone: any runner may still claim a queued job. Returns the ids marked.
    """
    now = time.time() if now is None else now
    jobs = JobRepository(db)
    with db.transaction() as conn:
        ids = jobs.expired(conn, now)
        for job_id in ids:
            jobs.interrupt(conn, job_id, now)
    if ids:
        log.warning("jobs with an expired lease marked interrupted", extra={"jobs": ids})
    return ids


def finished_under(db: Database, job_id: int, token: str) -> bool:
    """Whether the job ended with its final write made under ``token`` (its worker finished it
    and may still be exiting): a heartbeat that no longer renews it is then no reason to stop
    the worker. A job recovered since (``interrupted``: token cleared) or re-claimed (another
    token) is not."""
    row = JobRepository(db).run_state(job_id)
    return row is not None and row["run_token"] == token and row["state"] != "running"


def cancel_requested(db: Database, job_id: int, token: str) -> bool:
    """True when cancel was asked for, or the job is no longer this worker's."""
    row = JobRepository(db).run_state(job_id)
    return row is None or bool(row["cancel_requested"]) or row["run_token"] != token or row["state"] != "running"


def finish(db: Database, job_id: int, token: str, state: JobState, *, error: str | None = None,
           gate: GateReport | None = None, version_id: int | None = None) -> bool:
    """Final write of a run (only if the job is still this worker's and running)."""
    now = time.time()
    with db.transaction() as conn:
        return JobRepository(db).finish(conn, job_id, token, state.value, error=error, gate=_gate_doc(gate),
                                        version_id=version_id, now=now)


def complete_job(store: DataStore, job_id: int, token: str, *, weights: bytes | None,
                 new_version: NewVersion | None, status: str, promote: bool, state: JobState,
                 gate: GateReport | None, error: str | None) -> int | None:
    """The worker's final write, all or nothing.

    Stores ``weights`` as a blob first (asserted, then written: an unused one is swept after the
    grace period), then in ONE
    database transaction, only if job ``job_id`` is still ``running`` under ``token``:
    registers ``new_version`` with ``status`` (``accepted`` / ``rejected`` / ``candidate``),
    moves the camera's production pointer to it when ``promote`` (only an accepted version
    may be promoted), and finishes the job in ``state`` with ``gate``, ``error`` and the
    version id. If the job is no longer this token's, nothing is registered or changed.

    Returns:
        The new version id; ``None`` when no version was given (``weights`` / ``new_version``
        None) or when the job was no longer ours (then nothing was written).

    Raises:
        ValueError: ``weights`` without ``new_version`` (or the reverse), an unknown
            ``status``, or ``promote`` of a version that is not accepted or has no camera.
    """
    if (weights is None) != (new_version is None):
        raise ValueError("complete_job: give weights and new_version together, or neither")
    if status not in ("candidate", "accepted", "rejected"):
        raise ValueError(f"complete_job: unknown version status {status!r}")
    if promote and new_version is not None and (status != "accepted" or new_version.camera_id is None):
        raise ValueError("complete_job: only an accepted version of a camera can be promoted")
    ref = store.put_blobs([weights])[0] if weights is not None else None
    now = time.time()
    jobs = JobRepository(store.db)
    with store.db.transaction() as conn:
        if not jobs.is_running(conn, job_id, token):
            log.warning("job no longer ours at completion; nothing registered", extra={"job": job_id})
            return None
        version_id = None
        if new_version is not None and ref is not None:
            meta = dataclasses.replace(new_version, status=status, job_id=job_id)
            versions = VersionRepository(store.db)
            version_id = versions.insert(conn, ref.sha256, ref.size, meta)
            if promote:
                assert meta.camera_id is not None
                versions.move_pointer(conn, meta.camera_id, version_id, "promote")
        jobs.finish(conn, job_id, token, state.value, error=error, gate=_gate_doc(gate), version_id=version_id, now=now)
    return version_id


def _gate_doc(gate: GateReport | None) -> dict[str, Any] | None:
    """The gate report as the document the job row stores (None stays None)."""
    return None if gate is None else gate.model_dump(mode="json")


def job_counts(db: Database) -> dict[str, int]:
    return JobRepository(db).counts()


def running_steps_per_s(db: Database) -> float:
    return JobRepository(db).running_steps_per_s()
