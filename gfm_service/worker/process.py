"""The adaptation worker process: one job, start to finish, then exit.

Reads the job from the database (SQLite or PostgreSQL), loads the base version's weights
and the clips from the blob store, and runs the library's one adaptation entry point
(:func:`adaptation.adapt.adapt`: the triplet source with its pose mode and motion gate, the
training loop, the gate on held-out triplets and on the camera's reference triplets from earlier
jobs, :mod:`gfm_service.worker.reference`) with callbacks that write progress and stop on cancel (or when the
parent API process is gone). In the default ``adapter`` mode (``JobSpec.adapt_mode``) the
candidate is stored as an adapter on the parent's base (the full version at the root of its
lineage); in ``full`` mode as a whole checkpoint, which, when accepted, is first exported for
the runtime the service serves it with (ONNX Runtime by default on a CPU), so its promotion
swaps at once.
Then, in one transaction conditional on the run token the runner issued, it registers the
candidate (accepted or rejected with the gate's reasons), promotes it when asked and
accepted, and finishes the job. A run in which no update was applied is no new version.
Training runs on ``GFM_ADAPT_DEVICE`` (a GPU the process sees, by default).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from adaptation.adapt import AdaptConfig, AdapterStart, AdaptOutcome, adapt, lineage_step_weight, weights_digest
from adaptation.batch import TripletBatch
from adaptation.gate import GateResult
from adaptation.losses import LossConfig
from adaptation.training import StepLog, TrainConfig
from adaptation.triplets import ClipFrames, SourceConfig, StaticClipError, TripletSource
from gfm_service.logs import configure_logging
from gfm_service.schemas.adaptations import JobSpec, JobState, PoseMode
from gfm_service.schemas.models import GateReport, HeldoutRef, ModelVersionPublic, Provenance
from gfm_service.services import jobs as job_states
from gfm_service.services.cameras import CameraService
from gfm_service.services.clips import ClipService, motion_config
from gfm_service.services.registry import ModelRegistry, NewVersion
from gfm_service.services.runtimes import export_for_registration
from models.config import input_size
from gfm_service.services.weights import adapter_to_bytes, checkpoint_to_bytes, load_adapter_bytes, load_weights
from gfm_service.settings import Settings
from gfm_service.store import Database, DataStore, sha256_hex
from gfm_service.store.repositories import JobRepository
from gfm_service.worker.lineage import adapted_ancestors
from gfm_service.worker.reference import reference_triplets
from models.adapters import AdaptMode
from models.checks import GeometryInputError
from models.gfm import GfM

__all__ = ["JobInputs", "adapt_config", "load_inputs", "main", "provenance", "record_outcome", "run_job", "source_config"]

log = logging.getLogger("gfm_service.worker")


def with_gamma_range(model: GfM, gamma_min: float | None, gamma_max: float | None) -> GfM:
    """``model`` with the camera's output gamma range (same weights, new config), or as is
    when the camera states none or the same one."""
    if gamma_min is None or gamma_max is None or (gamma_min, gamma_max) == (model.config.gamma_min, model.config.gamma_max):
        return model
    ranged = GfM(dataclasses.replace(model.config, gamma_min=gamma_min, gamma_max=gamma_max))
    ranged.load_state_dict(model.state_dict())
    return ranged


def gate_report(gate: GateResult) -> GateReport:
    """The gate's result in the public schema (non-finite numbers become null)."""
    return GateReport.model_validate(gate.as_dict())


class _Stop(Exception):
    """The job is no longer ours (cancelled, interrupted, or the API process died)."""


def adapt_config(settings: Settings, spec: JobSpec, step_weight: float) -> AdaptConfig:
    """The job's loop, objective and gate settings (the CLI's defaults are the same values);
    ``step_weight`` from the parent's lineage (:attr:`JobInputs.step_weight`)."""
    train = TrainConfig(steps=spec.steps, batch_size=settings.batch_size, lr=spec.learning_rate, seed=spec.seed,
                        time_budget_s=spec.time_budget_s, checkpoint_every=spec.steps + 1)
    return AdaptConfig(train=train, loss=LossConfig(w_keep=settings.adapt_keep_weight), gate=settings.gate_config(), use_canary=settings.gate_canary,
                       device=settings.adapt_device, mode=spec.adapt_mode, adapter_lr_scale=settings.adapter_lr_scale,
                       step_weight=step_weight)


def source_config(settings: Settings, pose_mode: PoseMode) -> SourceConfig:
    return SourceConfig(pose_mode=pose_mode, motion=motion_config(settings),
                        heldout_fraction=settings.heldout_fraction, max_heldout=settings.gate_max_triplets)


class _Progress:
    """Per-step callback and stop check of one job: progress rows every ``progress_every_s``,
    cancellation and loss of the parent process checked before every step."""

    def __init__(self, db: Database, job_id: int, token: str, total: int, every_s: float,
                 parent_pid: int | None) -> None:
        self.db, self.job_id, self.token, self.total = db, job_id, token, total
        self.every_s, self.parent_pid = every_s, parent_pid
        self.start = self.last = time.monotonic()

    def should_stop(self) -> bool:
        if job_states.cancel_requested(self.db, self.job_id, self.token):
            raise _Stop("cancel")
        if self.parent_pid is not None and os.getppid() != self.parent_pid:
            raise _Stop("parent gone")
        return False

    def pose_pair(self, done: int, total: int) -> None:
        """After each frame pair of pose estimation (before the first step): stop on cancel, and
        report ``pose_pairs_done`` / ``pose_pairs_total`` as the job's terms at step 0."""
        self.should_stop()
        now = time.monotonic()
        if now - self.last >= self.every_s or done == total:
            terms = {"pose_pairs_done": float(done), "pose_pairs_total": float(total)}
            if not job_states.report_progress(self.db, self.job_id, self.token, 0, terms, 0.0, None):
                raise _Stop("lost")
            self.last = now

    def __call__(self, log: StepLog) -> bool:
        now = time.monotonic()
        if now - self.last >= self.every_s or log.step == self.total:
            sps = log.step / max(now - self.start, 1e-9)
            eta = (self.total - log.step) / sps if sps > 0 else None
            terms = {k: v for k, v in log.terms.items() if math.isfinite(v)}
            if not job_states.report_progress(self.db, self.job_id, self.token, log.step, terms, sps, eta):
                raise _Stop("lost")
            self.last = now
        return False


@dataclass(frozen=True)
class JobInputs:
    """What one job adapts: the parent network (with the camera's gamma range; an adapter
    parent merged onto its base), the camera's triplets, and the full version an adapter
    candidate applies to (the parent itself, or the parent's base)."""

    parent: GfM
    source: TripletSource
    root: ModelVersionPublic
    start: AdapterStart | None = None
    reference: TripletBatch | None = None
    step_weight: float = 1.0


def load_inputs(settings: Settings, store: DataStore, spec: JobSpec,
                pose_progress: Callable[[int, int], None] | None = None) -> JobInputs:
    """The parent's weights (sha256-checked) and the clips, as the library's triplet source
    (``pose_progress(done, total)`` after each frame pair whose pose is estimated)."""
    cameras = CameraService(store.db)
    camera = cameras.spec(spec.camera_id)
    registry = ModelRegistry(store)
    parent_version, parent_bytes = registry.merged_weights(spec.base_version)  # sha256-checked
    parent = with_gamma_range(load_weights(parent_bytes).model, camera.gamma_min, camera.gamma_max)
    root, start = parent_version, None
    if parent_version.base_id is not None:  # an adapter parent: the new adapter continues its factors on its base
        root, root_bytes = registry.verified_weights(parent_version.base_id)
        _, adapter = registry.verified_weights(parent_version.id)
        start = AdapterStart(base=load_weights(root_bytes).model, adapter=load_adapter_bytes(adapter))
    size = input_size(parent.config, settings.model_width, settings.model_height)
    K = np.array(camera.intrinsics.matrix(), dtype=np.float64)
    normal_ref = np.asarray(camera.mounting.reference_normal(), dtype=np.float64)
    static_mask = camera.static_mask_region()
    clips = ClipService(store, cameras, settings)
    frames = [ClipFrames(frames=d.frames, K=K, camera_height=camera.camera_height, normal_ref=normal_ref,
                         poses=d.poses, name=f"clip {cid}", static_mask=static_mask)
              for cid, d in ((cid, clips.load(cid)) for cid in spec.clip_ids)]
    source = TripletSource(frames, size, source_config(settings, spec.pose_mode), progress=pose_progress)
    reference = reference_triplets(registry, clips, spec.base_version, spec.camera_id, settings.gate_reference_jobs,
                                   settings.gate_max_triplets, K, camera.camera_height, normal_ref, size, static_mask)
    ancestors = adapted_ancestors(registry, spec.base_version, spec.camera_id,
                                  math.ceil(1 / settings.adapt_min_step_weight))  # more cannot lower the weight
    return JobInputs(parent=parent, source=source, root=root, start=start, reference=reference,
                     step_weight=lineage_step_weight(ancestors, settings.adapt_min_step_weight))


def provenance(job_id: int, spec: JobSpec, outcome: AdaptOutcome, source: TripletSource,
               step_weight: float, keep_weight: float) -> Provenance:
    """What an adapted version records about how it was made."""
    summary = outcome.summary
    last = summary.history[-1] if summary.history else {}
    return Provenance(
        trained=True, source="adaptation", parent_version=spec.base_version, job_id=job_id,
        camera_id=spec.camera_id, clip_ids=spec.clip_ids, steps=summary.steps_done,
        applied_steps=summary.applied_steps, skipped_steps=summary.skipped_steps,
        pose_mode=spec.pose_mode.value, learning_rate=spec.learning_rate, seed=spec.seed, step_weight=step_weight,
        keep_weight=keep_weight, weights_digest=weights_digest(outcome.model), triplets=outcome.source,
        heldout_frames=[HeldoutRef(clip_id=spec.clip_ids[r.clip], frame=r.target, prev=r.prev, next=r.next,
                                   poses=source.relative_poses(r).tolist())  # the gate's fixed poses
                        for r in source.heldout],
        final_terms={k: v for k, v in last.items() if k != "step" and math.isfinite(v)},
    )


def record_outcome(settings: Settings, store: DataStore, job_id: int, token: str, spec: JobSpec,
                   outcome: AdaptOutcome, inputs: JobInputs) -> JobState:
    """The job's one final write (:func:`gfm_service.services.jobs.complete_job`): a candidate
    version (an adapter on ``inputs.root``, or a whole checkpoint), accepted or rejected by the
    gate and promoted when asked and accepted, or no version with the reason. An accepted
    whole checkpoint is first exported for the runtime the service serves it with, so
    promoting it is an instant swap (adapters are served on their shared base)."""
    source = inputs.source
    reason = outcome.no_model_reason()
    gate = None if outcome.gate is None else gate_report(outcome.gate)
    if reason is not None or gate is None:
        job_states.complete_job(store, job_id, token, weights=None, new_version=None, status="rejected",
                                promote=False, state=JobState.rejected, gate=gate,
                                error=f"{reason}; no new version")
        return JobState.rejected
    prov = provenance(job_id, spec, outcome, source, inputs.step_weight, settings.adapt_keep_weight)
    state = JobState.succeeded if gate.passed else JobState.rejected
    adapter = spec.adapt_mode is AdaptMode.adapter
    if adapter:
        assert outcome.adapter is not None, "an adapter-mode run returns its adapter"
        weights = adapter_to_bytes(outcome.adapter, outcome.model.config, inputs.root.sha256, prov)
        if gate.passed:  # the base's adapter graph, if it has none yet: one per base serves every camera
            _export(settings, inputs.parent if inputs.start is None else inputs.start.base, inputs.root.sha256,
                    adapter_graph=True)
    else:
        weights = checkpoint_to_bytes(outcome.model, prov)
        if gate.passed:
            _export(settings, outcome.model, sha256_hex(weights))
    version_id = job_states.complete_job(
        store, job_id, token, weights=weights,
        new_version=NewVersion(
            source="adaptation", status="candidate", config=outcome.model.config.to_dict(), provenance=prov,
            parent_id=spec.base_version, camera_id=spec.camera_id, clip_ids=tuple(spec.clip_ids),
            gate=gate, job_id=job_id, kind="adapter" if adapter else "full",
            base_id=inputs.root.id if adapter else None,
        ),
        status="accepted" if gate.passed else "rejected", promote=gate.passed and spec.promote, state=state,
        gate=gate, error=None if gate.passed else "; ".join(gate.reasons),
    )
    log.info("job finished", extra={"job": job_id, "state": state.value, "version": version_id})
    return state


def _export(settings: Settings, model: GfM, sha256: str, adapter_graph: bool = False) -> None:
    """The serving runtime's export of the weights ``sha256`` (``model``), or of that base's adapter
    graph (a failure leaves the export to the first load)."""
    try:
        path = export_for_registration(settings, model, sha256, adapter_graph)
    except Exception:  # noqa: BLE001 - the version is still good; the service exports it on load
        log.exception("ONNX export at registration failed; the service will export on first load")
        return
    if path is not None:
        log.info("exported for serving", extra={"path": str(path)})


def run_job(settings: Settings, job_id: int, token: str, parent_pid: int | None = None) -> JobState:
    """Run one claimed job to a final state; returns the state written.

    Load the inputs, run the library's :func:`adaptation.adapt.adapt`, record the outcome;
    cancellation, a lost lease and failures end in their own states.
    """
    torch.set_num_threads(settings.worker_torch_threads)
    store = DataStore.from_settings(settings)
    db = store.db
    row = JobRepository(db).get(job_id)
    if row is None:
        raise RuntimeError(f"job {job_id} does not exist")
    spec = job_states.job_from_row(row).spec
    try:
        progress = _Progress(db, job_id, token, spec.steps, settings.progress_every_s, parent_pid)
        inputs = load_inputs(settings, store, spec, pose_progress=progress.pose_pair)
        progress.start = time.monotonic()  # steps per second count from the first step
        outcome = adapt(inputs.parent, inputs.source, adapt_config(settings, spec, inputs.step_weight), callbacks=[progress],
                        should_stop=progress.should_stop, start=inputs.start, reference=inputs.reference)
        progress.should_stop()  # re-check before the gate's result is written
        return record_outcome(settings, store, job_id, token, spec, outcome, inputs)
    except _Stop as stop:
        if str(stop) == "cancel":
            job_states.finish(db, job_id, token, JobState.cancelled, error="cancelled on request")
            return JobState.cancelled
        log.warning("job no longer ours; stopping", extra={"job": job_id, "reason": str(stop)})
        return JobState.interrupted
    except (StaticClipError, GeometryInputError) as e:
        job_states.finish(db, job_id, token, JobState.failed, error=str(e))
        return JobState.failed
    except Exception as e:  # noqa: BLE001 - the job records whatever broke it
        log.error("job failed", extra={"job": job_id, "exc": traceback.format_exc()})
        job_states.finish(db, job_id, token, JobState.failed, error=f"{type(e).__name__}: {e}")
        return JobState.failed


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print("usage: python -m gfm_service.worker JOB_ID RUN_TOKEN PARENT_PID  (settings JSON on stdin)", file=sys.stderr)
        return 2
    settings = Settings.model_validate_json(sys.stdin.read())
    configure_logging(settings.log_level, settings.log_json)
    run_job(settings, int(args[0]), args[1], int(args[2]))
    return 0
