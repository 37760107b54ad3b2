"""The Ray job runner (``GFM_RUNNER=ray``): every claimed job runs as one Ray task with
declared resources (``ray_num_cpus``, ``ray_num_gpus``), several at once.

The task calls the same worker entry point as the local runner
(:func:`gfm_service.worker.process.run_job`), which reads the job and its clips through the
configured database and blob store and writes progress, the gate's result and the
candidate there; so on a cluster the replicas, the workers and the registry meet only in
PostgreSQL and the bucket.

This replica keeps up to ``ray_max_jobs`` tasks in flight, claiming jobs with
``max_jobs_per_camera`` (no camera takes every slot) and renewing each job's lease while
its task lives. Cancellation: the worker sees the job's cancel flag before every step; a
task that has not stopped ``ray_cancel_grace_s`` after the request is cancelled by
``ray.cancel(force=True)``. A task whose Ray worker or node died (not an error in the job)
leaves the job ``interrupted``, which a client may retry; tasks are never retried by Ray
itself (``max_retries=0``), because a job's state machine decides that. Ray tasks share
their owner's fate: when this replica dies its tasks end, their leases expire, and another
replica marks those jobs interrupted.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from gfm_service.schemas.adaptations import JobState
from gfm_service.services import jobs as job_states
from gfm_service.settings import Settings
from gfm_service.store import Database
from gfm_service.store.extras import require

__all__ = ["RayRunner", "RayUnavailable", "run_on_ray", "task_settings_json", "without_password"]

log = logging.getLogger("gfm_service.ray_runner")


class RayUnavailable(RuntimeError):
    """The replica cannot join its Ray cluster (unreachable, or refused: a missing or wrong token)."""


def without_password(url: str) -> str:
    """``url`` without a password (``user:pw@`` or a ``password=`` query parameter)."""
    parts = urlsplit(url)
    netloc = parts.netloc
    if "@" in netloc:
        userinfo, host = netloc.rsplit("@", 1)
        netloc = f"{userinfo.split(':', 1)[0]}@{host}"
    query = urlencode([(k, v) for k, v in parse_qsl(parts.query, keep_blank_values=True) if k != "password"])
    return urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


def task_settings_json(settings: Settings) -> str:
    """The settings a job's Ray task gets as its argument, which Ray shows in its dashboard,
    state API and logs: no tokens (a worker needs none) and the database URL without its
    password. The task takes the password from its node's environment (:func:`run_on_ray`)."""
    public = settings.model_copy(update={"infer_tokens": [], "camera_tokens": {}, "read_tokens": [], "admin_tokens": [],
                                         "database_url": None if settings.database_url is None
                                         else without_password(settings.database_url)})
    return public.model_dump_json()


def run_on_ray(settings_json: str, job_id: int, token: str) -> str:
    """The body of a job's Ray task: :func:`run_job` in the Ray worker; returns the final state.

    ``settings_json`` is :func:`task_settings_json`'s (no secrets). The database password comes
    from the Ray node's environment: ``GFM_DATABASE_URL`` there replaces the URL, or libpq's own
    ``PGPASSWORD`` / ``PGPASSFILE`` supply it (docs/SCALING.md)."""
    from gfm_service.logs import configure_logging
    from gfm_service.worker.process import run_job

    settings = Settings.model_validate_json(settings_json)
    if os.environ.get("GFM_DATABASE_URL"):
        settings = settings.model_copy(update={"database_url": os.environ["GFM_DATABASE_URL"]})
    configure_logging(settings.log_level, settings.log_json)
    return run_job(settings, job_id, token).value


@dataclass
class _InFlight:
    job_id: int
    token: str
    cancel_seen_at: float | None = None
    cancelled_by_us: bool = False


class RayRunner:
    """Claims queued jobs and runs them as Ray tasks (see the module docstring)."""

    def __init__(self, db: Database, settings: Settings, poll_s: float = 0.2) -> None:
        self._ray = require("ray", "GFM_RUNNER=ray")
        self.db = db
        # the task's settings: same store, absolute data dir (a Ray worker has its own cwd)
        self.settings = settings.model_copy(update={"data_dir": settings.data_dir.resolve()})
        self._task_settings = task_settings_json(self.settings)
        self.poll_s = poll_s
        self.lease_s = settings.job_lease_s
        self._inflight: dict[Any, _InFlight] = {}  # ObjectRef -> job
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_beat = self._last_recovery = 0.0
        self._task: Any = None

    def start(self) -> None:
        if self._thread is not None:
            return
        ray = self._ray
        if not ray.is_initialized():
            address = self.settings.ray_address or "auto"
            try:
                ray.init(address=address, namespace="gfm", log_to_driver=False, ignore_reinit_error=True)
            except Exception as e:  # noqa: BLE001 - Ray raises several types (ConnectionError, AuthenticationError)
                raise RayUnavailable(
                    f"GFM_RUNNER=ray cannot join the Ray cluster at {address}: {type(e).__name__}: {e}. "
                    "A cluster with token authentication (Ray's default from 2.61) needs its token in this "
                    "process's environment: RAY_AUTH_TOKEN_PATH=<file> (preferred) or RAY_AUTH_TOKEN, "
                    "see docs/SCALING.md") from e
        self._task = ray.remote(run_on_ray).options(num_cpus=self.settings.ray_num_cpus,
                                                    num_gpus=self.settings.ray_num_gpus, max_retries=0)
        log.info("ray runner started", extra={"cluster": ray.cluster_resources(), "slots": self.settings.ray_max_jobs})
        self._thread = threading.Thread(target=self._loop, name="gfm-ray-runner", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        """Stop taking jobs; tasks still running are cancelled and their jobs marked interrupted."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout)
        for ref, job in list(self._inflight.items()):
            self._ray.cancel(ref, force=True)
            job_states.finish(self.db, job.job_id, job.token, JobState.interrupted,
                              error="server stopped during the job")
        self._inflight.clear()

    def running_jobs(self) -> list[int]:
        return [j.job_id for j in self._inflight.values()]

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                now = time.monotonic()
                if now - self._last_recovery >= self.lease_s / 2:
                    self._last_recovery = now
                    job_states.recover_expired(self.db)
                self._collect()
                if now - self._last_beat >= min(self.lease_s / 4, 1.0):
                    self._last_beat = now
                    self._beat()
                self._fill()
            except Exception:  # noqa: BLE001 - the runner must outlive any one job
                log.exception("ray runner error")
                self._stop.wait(1.0)
            self._stop.wait(self.poll_s)

    def _fill(self) -> None:
        while len(self._inflight) < self.settings.ray_max_jobs and not self._stop.is_set():
            claimed = job_states.claim_next(self.db, self.lease_s, max_per_camera=self.settings.max_jobs_per_camera)
            if claimed is None:
                return
            job_id, token = claimed
            ref = self._task.remote(self._task_settings, job_id, token)
            self._inflight[ref] = _InFlight(job_id, token)
            log.info("job submitted to ray", extra={"job": job_id})

    def _beat(self) -> None:
        """Renew leases; enforce cancellation on tasks that did not stop on their own."""
        for ref, job in list(self._inflight.items()):
            if not job_states.heartbeat(self.db, job.job_id, job.token):
                if not job_states.finished_under(self.db, job.job_id, job.token):  # else: the task is only returning
                    log.warning("job no longer ours; cancelling its task", extra={"job": job.job_id})
                    self._ray.cancel(ref, force=True)
                continue
            if job_states.cancel_requested(self.db, job.job_id, job.token):
                job.cancel_seen_at = job.cancel_seen_at or time.monotonic()
                if not job.cancelled_by_us and time.monotonic() - job.cancel_seen_at >= self.settings.ray_cancel_grace_s:
                    log.warning("cancelled job still running; ray.cancel", extra={"job": job.job_id})
                    job.cancelled_by_us = True
                    self._ray.cancel(ref, force=True)

    def _collect(self) -> None:
        if not self._inflight:
            return
        done, _ = self._ray.wait(list(self._inflight), num_returns=len(self._inflight), timeout=0)
        for ref in done:
            job = self._inflight.pop(ref)
            self._settle(ref, job)

    def _settle(self, ref: Any, job: _InFlight) -> None:
        """Record how a finished task ended, unless the worker already wrote the final state."""
        errors = self._ray.exceptions
        try:
            state = self._ray.get(ref)
            log.info("ray task finished", extra={"job": job.job_id, "state": state})
            outcome, error = JobState.failed, "the worker returned before finishing the job"
        except errors.TaskCancelledError:
            outcome, error = ((JobState.cancelled, "cancelled on request (ray.cancel)") if job.cancelled_by_us
                              else (JobState.interrupted, "the job's Ray task was cancelled"))
        except errors.RayTaskError as e:  # the task body raised (run_job itself records its own errors)
            outcome, error = JobState.failed, f"ray task failed: {e}"
        except errors.RayError as e:  # worker process or node lost: not the job's fault, retryable
            outcome, error = JobState.interrupted, f"the Ray worker running the job was lost: {type(e).__name__}"
        if job_states.finish(self.db, job.job_id, job.token, outcome, error=error):
            log.warning("job ended by its ray task", extra={"job": job.job_id, "state": outcome.value, "error": error})
