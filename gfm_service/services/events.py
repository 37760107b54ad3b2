"""Server-sent progress events of a job, produced by polling the database."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

from gfm_service.schemas.adaptations import TERMINAL_STATES, JobEvent
from gfm_service.services.jobs import JobService

__all__ = ["job_events"]


async def job_events(jobs: JobService, job_id: int, poll_s: float = 0.25, heartbeat_s: float = 10.0,
                     max_s: float = 3600.0) -> AsyncIterator[str]:
    """``text/event-stream`` chunks: a ``progress`` event whenever state or step changes,
    a final ``end`` event at a terminal state, ``: keep-alive`` comments in between."""
    last: tuple[str, int] | None = None
    last_sent = time.monotonic()
    deadline = last_sent + max_s
    while time.monotonic() < deadline:
        job = jobs.get(job_id)
        key = (job.state.value, job.step)
        if key != last:
            event = JobEvent(id=job.id, state=job.state, step=job.step, total=job.total, terms=job.terms,
                             eta_s=job.eta_s, version_id=job.version_id, error=job.error)
            kind = "end" if job.state in TERMINAL_STATES else "progress"
            yield f"event: {kind}\nid: {job.step}\ndata: {event.model_dump_json()}\n\n"
            last, last_sent = key, time.monotonic()
            if kind == "end":
                return
        elif time.monotonic() - last_sent > heartbeat_s:
            yield ": keep-alive\n\n"
            last_sent = time.monotonic()
        await asyncio.sleep(poll_s)
