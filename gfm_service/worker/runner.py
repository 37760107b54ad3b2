"""The job runner inside the API process: claims queued jobs and runs each in a separate
worker process (``python -m gfm_service.worker``), one at a time, so adaptation never
competes with inference for the interpreter.

The worker's output goes to ``<data_dir>/logs/job-<id>.log``. If a worker exits without
writing a final state, the runner marks the job ``failed`` with its exit code. On stop,
a running worker is terminated and its job marked ``interrupted`` (re-runnable).

Leases: the runner claims a job with a lease of ``Settings.job_lease_s`` and renews it
(:func:`jobs.heartbeat`) every quarter lease while its worker lives; if a renewal finds the
job no longer ours, the worker is stopped, unless the worker itself finished the job under our
token and is only exiting (:func:`jobs.finished_under`). Every runner also recovers, every half lease,
the running jobs whose lease expired (their server died), so several servers can share a
data dir: none touches a job another live server runs.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from typing import Protocol

from gfm_service.schemas.adaptations import JobState
from gfm_service.services import jobs as job_states
from gfm_service.settings import Settings
from gfm_service.store import Database

__all__ = ["JobRunner", "Runner", "make_runner"]

log = logging.getLogger("gfm_service.runner")


class Runner(Protocol):
    """The job-runner interface: :class:`JobRunner` runs queued jobs in local worker
    processes, :class:`~gfm_service.worker.ray_runner.RayRunner` as Ray tasks."""

    def start(self) -> None:
        """Begin taking queued jobs."""

    def stop(self, timeout: float = 10.0) -> None:
        """Stop; a job left running is marked interrupted."""


class JobRunner:
    def __init__(self, db: Database, settings: Settings, poll_s: float = 0.2) -> None:
        self.db = db
        self.settings = settings
        self.poll_s = poll_s
        self.lease_s = settings.job_lease_s
        self._last_recovery = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._current: tuple[int, str] | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="gfm-job-runner", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        with self._lock:
            proc, current = self._proc, self._current
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
        if current is not None:
            job_states.finish(self.db, current[0], current[1], JobState.interrupted, error="server stopped during the job")
        if self._thread is not None:
            self._thread.join(timeout=timeout)

    def _maybe_recover(self) -> None:
        if time.monotonic() - self._last_recovery >= self.lease_s / 2:
            self._last_recovery = time.monotonic()
            job_states.recover_expired(self.db)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._maybe_recover()
                claimed = job_states.claim_next(self.db, self.lease_s)
                if claimed is None:
                    self._stop.wait(self.poll_s)
                    continue
                self._run(*claimed)
            except Exception:  # noqa: BLE001 - the runner must outlive any one job
                log.exception("job runner error")
                self._stop.wait(1.0)

    def _run(self, job_id: int, token: str) -> None:
        logs = self.settings.data_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        with open(logs / f"job-{job_id}.log", "ab") as out:
            try:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "gfm_service.worker", str(job_id), token, str(os.getpid())],
                    stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT,
                    env={**os.environ, "OMP_NUM_THREADS": str(self.settings.worker_torch_threads)},
                )
                assert proc.stdin is not None
                proc.stdin.write(self.settings.model_dump_json().encode())
                proc.stdin.close()
            except OSError as e:
                job_states.finish(self.db, job_id, token, JobState.failed, error=f"could not start the worker: {e}")
                log.error("worker did not start", extra={"job": job_id, "error": str(e)})
                return
            with self._lock:
                self._proc, self._current = proc, (job_id, token)
            log.info("worker started", extra={"job": job_id, "pid": proc.pid})
            last_beat = time.monotonic()
            while proc.poll() is None and not self._stop.is_set():
                time.sleep(self.poll_s)
                if time.monotonic() - last_beat >= self.lease_s / 4:
                    last_beat = time.monotonic()
                    try:
                        ours = job_states.heartbeat(self.db, job_id, token)
                    except Exception:  # noqa: BLE001 - a failed renewal is retried; the lease has slack
                        log.exception("heartbeat failed", extra={"job": job_id})
                        ours = True
                    if not ours and proc.poll() is None and not job_states.finished_under(self.db, job_id, token):
                        log.warning("job no longer ours; stopping its worker", extra={"job": job_id})
                        proc.terminate()
                    self._maybe_recover()
        with self._lock:
            self._proc, self._current = None, None
        if self._stop.is_set():
            return
        code = proc.returncode
        if job_states.finish(self.db, job_id, token, JobState.failed, error=f"worker exited with code {code} "
                             f"before finishing (see logs/job-{job_id}.log)"):
            log.error("worker died", extra={"job": job_id, "code": code})
        else:
            log.info("worker exited", extra={"job": job_id, "code": code})


def make_runner(db: Database, settings: Settings) -> Runner:
    """The runner ``settings.runner`` selects (``GFM_RUNNER``: ``local`` or ``ray``)."""
    if settings.runner == "ray":
        from gfm_service.worker.ray_runner import RayRunner

        return RayRunner(db, settings)
    return JobRunner(db, settings)
