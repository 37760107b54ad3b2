"""The ``jobs`` table: submission, reads, cancel, and the state machine's conditional
writes (claim, progress, lease renewal, recovery, the final write).

Every write of a run is conditional on the job's ``run_token`` and on its still being
``running``, and says whether it took effect, so a stale worker changes nothing.
"""

from __future__ import annotations

from typing import Any

from gfm_service.store.db import Connection, Row, dumps
from gfm_service.store.repositories.base import Repository

__all__ = ["DEFAULT_LEASE_S", "JobRepository"]

DEFAULT_LEASE_S = 30.0
"""Lease of a claimed job when the claimer names none (``Settings.job_lease_s``), and of a
row that records none."""

_ACTIVE = "state IN ('queued', 'running')"
_RENEW = "lease_expires_at = ? + COALESCE(lease_s, %r)" % DEFAULT_LEASE_S
_OURS = "id = ? AND run_token = ? AND state = 'running'"


class JobRepository(Repository):
    # --- submission, reads, cancel -----------------------------------------------------
    def insert(self, conn: Connection, camera_id: str, spec: dict[str, Any], total: int, retry_of: int | None,
               now: float) -> int:
        """Enqueue a job (``queued``, ``total`` steps); returns its id."""
        cur = conn.execute(
            "INSERT INTO jobs (camera_id, spec, state, total, retry_of, created, updated) VALUES (?,?,?,?,?,?,?)"
            " RETURNING id",
            (camera_id, dumps(spec), "queued", total, retry_of, now, now),
        )
        return int(cur.fetchone()[0])

    def count_active(self, conn: Connection | None = None) -> int:
        """Jobs queued or running (inside ``conn``'s transaction when given)."""
        row = self._one(conn, f"SELECT COUNT(*) FROM jobs WHERE {_ACTIVE}")
        return int(row[0])

    def camera_has_active(self, camera_id: str) -> bool:
        """Whether a job of the camera is queued or running."""
        return self.db.query_one(f"SELECT 1 FROM jobs WHERE camera_id = ? AND {_ACTIVE} LIMIT 1",
                                 (camera_id,)) is not None

    def get(self, job_id: int) -> Row | None:
        """The job's row (``spec``, ``terms``, ``gate`` as JSON text), or None."""
        return self.db.query_one("SELECT * FROM jobs WHERE id = ?", (job_id,))

    def list(self, camera_id: str | None = None, state: str | None = None) -> list[Row]:
        """Job rows by id, of one camera and/or in one state when given."""
        return self._filtered("SELECT * FROM jobs WHERE 1 = 1", [("camera_id = ?", camera_id), ("state = ?", state)])

    def state(self, conn: Connection, job_id: int) -> str | None:
        """The job's state inside the caller's transaction, or None when it does not exist."""
        row = conn.execute("SELECT state FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else str(row["state"])

    def cancel_queued(self, conn: Connection, job_id: int, now: float) -> None:
        """Mark the job ``cancelled`` and finished (the caller saw it queued in this transaction)."""
        conn.execute("UPDATE jobs SET state = 'cancelled', finished = ?, updated = ? WHERE id = ?", (now, now, job_id))

    def request_cancel(self, conn: Connection, job_id: int, now: float) -> None:
        """Set the job's cancel flag, which its worker checks."""
        conn.execute("UPDATE jobs SET cancel_requested = 1, updated = ? WHERE id = ?", (now, job_id))

    def stream_outcomes(self, camera_id: str, limit: int) -> list[str]:
        """The final states of the camera's newest ``limit`` stream jobs that ended succeeded,
        rejected or failed, newest first."""
        rows = self.db.query(
            f"SELECT state FROM jobs WHERE camera_id = ? AND {self.db.dialect.json_field('spec', 'source')} = 'stream' "
            "AND state IN ('succeeded', 'rejected', 'failed') ORDER BY id DESC LIMIT ?",
            (camera_id, limit),
        )
        return [str(r["state"]) for r in rows]

    def counts(self) -> dict[str, int]:
        """How many jobs are in each state (states without jobs are absent)."""
        return {r["state"]: int(r["n"]) for r in self.db.query("SELECT state, COUNT(*) AS n FROM jobs GROUP BY state")}

    def running_steps_per_s(self) -> float:
        """The summed training speed of the running jobs."""
        row = self.db.query_one("SELECT COALESCE(SUM(steps_per_s), 0) AS s FROM jobs WHERE state = 'running'")
        return float(row["s"]) if row is not None else 0.0

    # --- the state machine ---------------------------------------------------------------
    def next_queued(self, conn: Connection, max_per_camera: int | None = None) -> int | None:
        """The oldest queued job, passing over cameras that run ``max_per_camera`` jobs already; None if none."""
        sql, params = "SELECT id FROM jobs q WHERE state = 'queued'", []
        if max_per_camera is not None:
            sql += " AND (SELECT COUNT(*) FROM jobs r WHERE r.camera_id = q.camera_id AND r.state = 'running') < ?"
            params.append(max_per_camera)
        row = conn.execute(sql + " ORDER BY id LIMIT 1", tuple(params)).fetchone()
        return None if row is None else int(row["id"])

    def claim(self, conn: Connection, job_id: int, token: str, lease_s: float, now: float) -> bool:
        """Move a still-queued job to ``running`` under ``token`` with a lease; False when it was not queued."""
        cur = conn.execute(
            "UPDATE jobs SET state = 'running', run_token = ?, started = ?, updated = ?, lease_s = ?,"
            " lease_expires_at = ? WHERE id = ? AND state = 'queued'",
            (token, now, now, lease_s, now + lease_s, job_id),
        )
        return cur.rowcount == 1

    def report_progress(self, conn: Connection, job_id: int, token: str, *, step: int, terms: dict[str, float],
                        steps_per_s: float, eta_s: float | None, now: float) -> bool:
        """Write progress and renew the lease; False when the job is not running under ``token``."""
        cur = conn.execute(
            f"UPDATE jobs SET step = ?, terms = ?, steps_per_s = ?, eta_s = ?, updated = ?, {_RENEW} WHERE {_OURS}",
            (step, dumps(terms), steps_per_s, eta_s, now, now, job_id, token),
        )
        return cur.rowcount == 1

    def renew_lease(self, conn: Connection, job_id: int, token: str, now: float) -> bool:
        """Extend the lease by the job's ``lease_s`` from ``now``; False when the job is not running under ``token``."""
        cur = conn.execute(f"UPDATE jobs SET {_RENEW} WHERE {_OURS}", (now, job_id, token))
        return cur.rowcount == 1

    def expired(self, conn: Connection, now: float) -> list[int]:
        """Ids of the running jobs whose lease expired before ``now`` (or that have none)."""
        rows = conn.execute(
            "SELECT id FROM jobs WHERE state = 'running' AND (lease_expires_at IS NULL OR lease_expires_at < ?)",
            (now,)).fetchall()
        return [int(r["id"]) for r in rows]

    def interrupt(self, conn: Connection, job_id: int, now: float) -> bool:
        """Mark a running job ``interrupted`` (its token cleared, the lease expiry as its error
        unless it has one); False when it was not running."""
        cur = conn.execute(
            "UPDATE jobs SET state = 'interrupted', finished = ?, updated = ?, run_token = NULL,"
            " error = COALESCE(error, 'the server running the job stopped (its lease expired)')"
            " WHERE id = ? AND state = 'running'",
            (now, now, job_id),
        )
        return cur.rowcount == 1

    def run_state(self, job_id: int) -> Row | None:
        """The job's ``cancel_requested``, ``run_token`` and ``state``, or None when it does not exist."""
        return self.db.query_one("SELECT cancel_requested, run_token, state FROM jobs WHERE id = ?", (job_id,))

    def is_running(self, conn: Connection, job_id: int, token: str) -> bool:
        """Whether the job is running under ``token``, inside the caller's transaction."""
        return conn.execute(f"SELECT 1 FROM jobs WHERE {_OURS}", (job_id, token)).fetchone() is not None

    def finish(self, conn: Connection, job_id: int, token: str, state: str, *, error: str | None,
               gate: dict[str, Any] | None, version_id: int | None, now: float) -> bool:
        """The final write of a run; False when the job is not running under ``token``."""
        cur = conn.execute(
            "UPDATE jobs SET state = ?, error = ?, gate = ?, version_id = ?, finished = ?, updated = ?, eta_s = 0"
            f" WHERE {_OURS}",
            (state, error, None if gate is None else dumps(gate), version_id, now, now, job_id, token),
        )
        return cur.rowcount == 1
