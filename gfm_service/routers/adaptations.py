"""Adaptation jobs: submit (202), read, stream progress (SSE), cancel, re-run."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query
from fastapi.responses import StreamingResponse

from gfm_service.deps import JobsDep, require_admin, require_infer, require_read
from gfm_service.schemas.adaptations import AdaptationCreate, JobPublic, JobState
from gfm_service.schemas.common import ERROR_RESPONSES, MAX_ID, ListPublic
from gfm_service.services.events import job_events

JobId = Annotated[int, Path(ge=1, le=MAX_ID)]

router = APIRouter(prefix="/adaptations", tags=["adaptations"], dependencies=[Depends(require_infer)],
                   responses=ERROR_RESPONSES)


@router.post("", response_model=JobPublic, status_code=202, dependencies=[Depends(require_admin)])
def create_job(body: AdaptationCreate, jobs: JobsDep) -> JobPublic:
    return jobs.submit(body)


@router.get("", response_model=ListPublic[JobPublic], dependencies=[Depends(require_read)])
def list_jobs(jobs: JobsDep, camera_id: Annotated[str | None, Query(max_length=64)] = None,
              state: JobState | None = None) -> ListPublic[JobPublic]:
    data = jobs.list(camera_id=camera_id, state=state)
    return ListPublic[JobPublic](data=data, count=len(data))


@router.get("/{job_id}", response_model=JobPublic, dependencies=[Depends(require_read)])
def get_job(job_id: JobId, jobs: JobsDep) -> JobPublic:
    return jobs.get(job_id)


@router.get("/{job_id}/events", response_class=StreamingResponse, dependencies=[Depends(require_read)],
            responses={200: {"content": {"text/event-stream": {}}}})
def job_event_stream(job_id: JobId, jobs: JobsDep) -> StreamingResponse:
    jobs.get(job_id)  # 404 before the stream starts
    return StreamingResponse(job_events(jobs, job_id), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.post("/{job_id}/cancel", response_model=JobPublic, dependencies=[Depends(require_admin)])
def cancel_job(job_id: JobId, jobs: JobsDep) -> JobPublic:
    return jobs.cancel(job_id)


@router.post("/{job_id}/retry", response_model=JobPublic, status_code=202, dependencies=[Depends(require_admin)])
def retry_job(job_id: JobId, jobs: JobsDep) -> JobPublic:
    return jobs.retry(job_id)
