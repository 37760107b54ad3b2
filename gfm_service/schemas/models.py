"""Model registry schemas: versions, production pointers and their history."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gfm_service.schemas.common import MAX_ID, Strict

__all__ = [
    "GateCheckPublic",
    "GateReport",
    "Provenance",
    "VersionStatus",
    "VersionSource",
    "VersionKind",
    "WeightsFormat",
    "ModelVersionPublic",
    "ProductionUpdate",
    "ProductionEvent",
    "ProductionPublic",
]

VersionStatus = Literal["candidate", "rejected", "accepted"]
VersionSource = Literal["base", "import", "adaptation"]
VersionKind = Literal["full", "adapter"]
"""``full``: a whole network; ``adapter``: a few parameters on the full version ``base_id``
(:mod:`models.adapters`)."""
WeightsFormat = Literal["merged", "adapter"]
"""What ``GET /v1/models/{id}/weights`` returns for an adapter version: the whole merged
network (the default: the same file format as a full version's), or the adapter file."""


class HeldoutRef(BaseModel):
    """A frame the gate held out: the centre of a held-out triplet, with the triplet's other two
    frames and the fixed poses the gate scored it with, so that later jobs of the camera can
    score their candidates on it again (the gate's reference triplets)."""

    clip_id: int
    frame: int
    prev: int | None = Field(None, description="the triplet's previous frame (null in versions made before it was kept)")
    next: int | None = Field(None, description="the triplet's next frame")
    poses: list[list[list[float]]] | None = Field(
        None, description="2x4x4 rigid transforms target -> [prev, next] (m) the gate scored with")


class Provenance(BaseModel):
    """Where a version's weights come from. Stored with the version and inside its checkpoint.

    The named fields are the ones the service writes and reads; a checkpoint trained by
    ``gfm train`` or imported may carry more (its training options, as strings), kept as
    extra fields so nothing recorded is lost.
    """

    model_config = ConfigDict(extra="allow")

    trained: bool = Field(True, description="false only for a base that is an untrained init")
    source: VersionSource | None = None
    note: str | None = Field(None, description="free text given with an import")
    base_weights_file: str | None = Field(None, description="the shipped weights file a base version was read from")
    parent_version: int | None = None
    job_id: int | None = None
    camera_id: str | None = None
    clip_ids: list[int] | None = None
    steps: int | str | None = Field(None, description="training steps run (a string in `gfm train` checkpoints)")
    applied_steps: int | None = None
    skipped_steps: int | None = None
    pose_mode: str | None = Field(None, description="given, estimated or learned")
    learning_rate: float | None = None
    seed: int | None = None
    step_weight: float | None = Field(None, description="the share of its job's step the version keeps "
                                      "(1: all of it; less after earlier adaptations of the camera)")
    keep_weight: float | None = Field(None, description="the weight of L_keep in its job's objective (0: off)")
    weights_digest: str | None = Field(None, description="sha256 of the float32 weights (comparable across runs)")
    triplets: dict[str, Any] | None = Field(None, description="the triplet source's report: used and dropped triplets, pose quality")
    heldout_frames: list[HeldoutRef] | None = Field(None, description="the gate's held-out frames (triplet centres)")
    final_terms: dict[str, float] | None = Field(None, description="loss terms of the last step")


class GateCheckPublic(BaseModel):
    """One acceptance check of :mod:`adaptation.gate`: measured value against its threshold."""

    name: str
    value: float | None = Field(description="the candidate's number; null where it could not be measured")
    threshold: float | None = Field(description="the limit; null where the check has none")
    passed: bool
    detail: str


class GateReport(BaseModel):
    """The gate's decision on a candidate (:class:`adaptation.gate.GateResult`)."""

    passed: bool
    checks: list[GateCheckPublic] = Field(default_factory=list)
    reasons: list[str] = Field(default_factory=list, description="why it was rejected, one line per failed check")
    metrics: dict[str, float | None] = Field(default_factory=dict, description="parent and candidate figures behind the checks")


class ModelVersionPublic(BaseModel):
    """An immutable registered checkpoint (weights are at ``/v1/models/{id}/weights``)."""

    id: int
    parent_id: int | None
    camera_id: str | None
    clip_ids: list[int]
    source: VersionSource
    status: VersionStatus
    config: dict[str, Any]
    provenance: Provenance
    gate: GateReport | None
    sha256: str = Field(description="sha256 of the stored file (for an adapter version, of the adapter file)")
    size: int = Field(description="bytes of the stored file")
    job_id: int | None
    created: float
    kind: VersionKind = Field("full", description="full: a whole network; adapter: parameters on base_id")
    base_id: int | None = Field(None, description="the full version an adapter applies to")
    merged_sha256: str | None = Field(None, description="sha256 of the standalone checkpoint GET "
                                      "/v1/models/{id}/weights returns by default: a full version's sha256; for an "
                                      "adapter (its base with it merged in) recorded when first built, null before")


class ProductionUpdate(Strict):
    """Body of ``PUT /v1/cameras/{camera_id}/production``: a version, or ``rollback``."""

    version: int | None = Field(None, ge=1, le=MAX_ID)
    rollback: bool = False

    @model_validator(mode="after")
    def _exactly_one(self) -> "ProductionUpdate":
        if (self.version is None) == (not self.rollback):
            raise ValueError("give either version (promote) or rollback=true")
        return self


class ProductionEvent(BaseModel):
    version_id: int
    previous_version_id: int | None
    action: Literal["promote", "rollback"]
    created: float


class ProductionPublic(BaseModel):
    camera_id: str
    version: int
    is_default: bool = Field(description="true when the camera has no pointer yet and uses the base")
    history: list[ProductionEvent]
