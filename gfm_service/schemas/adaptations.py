"""Adaptation job schemas."""

from __future__ import annotations

from enum import Enum
from typing import Any

from pydantic import BaseModel, Field, field_validator, model_validator

from adaptation.pose_mode import PoseMode  # the library's one enum; auto resolved in services.jobs
from gfm_service.schemas.common import MAX_STEPS, DbId, FiniteFloat, Strict
from gfm_service.schemas.models import GateReport
from models.adapters import AdaptMode

__all__ = ["JobState", "TERMINAL_STATES", "PoseMode", "DataSource", "AdaptationCreate", "JobSpec", "JobPublic", "JobEvent"]


class JobState(str, Enum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    rejected = "rejected"
    failed = "failed"
    cancelled = "cancelled"
    interrupted = "interrupted"


TERMINAL_STATES = frozenset({JobState.succeeded, JobState.rejected, JobState.failed, JobState.cancelled, JobState.interrupted})
RETRYABLE_STATES = frozenset({JobState.failed, JobState.cancelled, JobState.interrupted})


class DataSource(str, Enum):
    clips = "clips"
    stream = "stream"


class AdaptationCreate(Strict):
    """Body of ``POST /v1/adaptations``.

    ``retry_of`` re-runs an interrupted/failed/cancelled job with its stored spec (other
    fields must then be left out).
    """

    camera_id: str | None = None
    source: DataSource = DataSource.clips
    clip_ids: list[DbId] = Field(default_factory=list, max_length=256)
    base_version: DbId | None = Field(None, description="default: the camera's production version")
    steps: int | None = Field(None, ge=1, le=MAX_STEPS)
    time_budget_s: FiniteFloat | None = Field(None, gt=0, le=7 * 86400, description="seconds, at most a week")
    poses: PoseMode = PoseMode.auto
    promote: bool = False
    learning_rate: FiniteFloat | None = Field(None, gt=0, le=1.0, description="AdamW learning rate, (0, 1]")
    adapt_mode: AdaptMode | None = Field(None, description="adapter (a 0.9 MB version on the parent's base) or full; "
                                         "default: the service's GFM_ADAPT_MODE")
    retry_of: DbId | None = None

    @model_validator(mode="after")
    def _shape(self) -> "AdaptationCreate":
        if self.retry_of is not None:
            if self.camera_id is not None or self.clip_ids:
                raise ValueError("retry_of re-runs a stored spec: leave camera_id and clip_ids out")
            return self
        if self.camera_id is None:
            raise ValueError("camera_id is required")
        if self.source is DataSource.clips and not self.clip_ids:
            raise ValueError("clip_ids: give at least one clip (or source='stream')")
        if self.source is DataSource.stream and self.clip_ids:
            raise ValueError("clip_ids: not used with source='stream'")
        return self


class JobSpec(BaseModel):
    """The resolved, stored spec a worker runs (defaults filled in at submission)."""

    camera_id: str
    source: DataSource
    clip_ids: list[int]
    base_version: int
    steps: int
    time_budget_s: float | None
    pose_mode: PoseMode
    promote: bool
    learning_rate: float
    seed: int = 0
    adapt_mode: AdaptMode

    @model_validator(mode="before")
    @classmethod
    def _stored_before_adapters(cls, data: Any) -> Any:
        # specs stored before adapter versions existed trained every weight
        if isinstance(data, dict) and "adapt_mode" not in data:
            data = {**data, "adapt_mode": AdaptMode.full}
        return data

    @model_validator(mode="before")
    @classmethod
    def _stored_before_pose_modes(cls, data: Any) -> Any:
        # specs stored before pose estimation existed say poses_given: true/false
        if isinstance(data, dict) and "poses_given" in data and "pose_mode" not in data:
            given = bool(data["poses_given"])
            data = {k: v for k, v in data.items() if k != "poses_given"}
            data["pose_mode"] = PoseMode.given if given else PoseMode.learned
        return data

    @field_validator("pose_mode")
    @classmethod
    def _resolved(cls, mode: PoseMode) -> PoseMode:
        if mode is PoseMode.auto:  # services.jobs resolves auto against the clips before storing
            raise ValueError("a job's pose mode is resolved (given, estimated or learned), never auto")
        return mode

    @property
    def poses_given(self) -> bool:
        return self.pose_mode is PoseMode.given


class JobPublic(BaseModel):
    id: int
    camera_id: str
    state: JobState
    step: int
    total: int
    terms: dict[str, float] | None
    steps_per_s: float | None
    eta_s: float | None
    gate: GateReport | None
    version_id: int | None
    error: str | None
    retry_of: int | None
    spec: JobSpec
    created: float
    started: float | None
    finished: float | None


class JobEvent(BaseModel):
    """One server-sent event of ``GET /v1/adaptations/{id}/events`` (``data:`` is this JSON)."""

    id: int
    state: JobState
    step: int
    total: int
    terms: dict[str, float] | None
    eta_s: float | None
    version_id: int | None
    error: str | None
