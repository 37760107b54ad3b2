"""The one typed settings class of the service (environment prefix ``GFM_``).

Every limit the API enforces lives here, so that tests, the CLI and a container all set
them the same way (``GFM_MAX_UPLOAD_BYTES=...`` or ``Settings(max_upload_bytes=...)``).
Nothing is read at import time: :func:`gfm_service.app.create_app` takes an instance.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from adaptation.adapt import DEVICE_PATTERN, LINEAGE_MIN_STEP_WEIGHT, AdaptConfig, AdaptMode
from adaptation.gate import GateConfig
from adaptation.losses import LossConfig
from adaptation.training import TrainConfig
from adaptation.triplets import MotionConfig, SourceConfig
from models.registry import DEFAULT_VARIANT

__all__ = ["Settings", "LOOPBACK_HOSTS"]

LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})


class Settings(BaseSettings):
    """Service configuration.

    Tokens (:mod:`gfm_service.auth`, docs/SECURITY.md): ``infer_tokens`` may infer and read
    cameras and accepted versions; ``camera_tokens`` (token -> cameras) may do that and post and
    read stream frames, for their cameras only; ``read_tokens`` may read everything;
    ``admin_tokens`` may also write. With none configured, auth is off.
    """

    # inf survives the JSON the worker process gets its settings in (gate_reference_margin)
    model_config = SettingsConfigDict(env_prefix="GFM_", extra="forbid", frozen=True, ser_json_inf_nan="constants")

    data_dir: Path = Field(Path("./gfm-data"), description="SQLite database and blob store")
    # Scale-out engines (the `scale` extra; docs/SCALING.md). None: the embedded defaults in data_dir.
    database_url: str | None = Field(None, description="postgresql://user:pass@host:port/db; None: SQLite in data_dir")
    blob_url: str | None = Field(None, description="s3://bucket/prefix; None: local blobs in data_dir")
    s3_endpoint_url: str | None = Field(None, description="S3-compatible endpoint (MinIO, Ceph); None: AWS")
    s3_region: str | None = None
    s3_cache_bytes: int = Field(2 << 30, ge=1 << 20,
                                description="bound of the local read-through cache of S3 blobs (bytes; least recently used dropped)")
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    infer_tokens: list[str] = Field(default_factory=list)
    camera_tokens: dict[str, list[str]] = Field(default_factory=dict, description="token -> the cameras it is bound "
                                                "to (JSON object): infer and post/read frames on those only")
    read_tokens: list[str] = Field(default_factory=list)
    admin_tokens: list[str] = Field(default_factory=list)

    # Limits on input.
    max_upload_bytes: int = Field(64 * 1024 * 1024, gt=0)
    max_weights_bytes: int = Field(512 * 1024 * 1024, gt=0, description="largest imported checkpoint")
    max_image_pixels: int = Field(4096 * 4096, gt=0)
    max_output_pixels: int = Field(2560 * 1440, gt=0, description="largest output_size=input map (width x height)")
    max_json_map_pixels: int = Field(1280 * 720, gt=0,
                                     description="largest maps a JSON answer carries (base64 .npy); larger: format=npz")
    max_json_bytes: int = Field(1024 * 1024, gt=0, description="largest JSON (or other non-upload) request body")
    max_clip_pixels: int = Field(2**28, gt=0, description="most decoded pixels (frames x width x height) per clip")
    max_job_pixels: int = Field(2**29, gt=0, description="most decoded pixels (frames x width x height) of the clips "
                                "one job lists: the worker holds them in memory, 3 bytes a pixel (1.6 GB)")
    max_clip_frames: int = Field(2000, ge=3)
    min_clip_frames: int = Field(3, ge=3)
    max_queue_length: int = Field(8, ge=1, description="queued + running jobs before 429")
    job_lease_s: float = Field(30.0, ge=1.0, le=3600.0,
                               description="a running job's lease; renewed by heartbeats, recoverable once expired")
    stream_buffer_size: int = Field(256, ge=3)

    # Blob garbage collection (docs/ARCHITECTURE.md, "Blob references and the sweep").
    blob_grace_s: float = Field(3600.0, ge=0, description="a blob no row uses is deleted once it has been unused "
                                "(and not re-asserted by a write) for this long")
    blob_sweep_interval_s: float = Field(600.0, ge=0, description="how often the background sweep runs (on one "
                                         "replica at a time, under a lease); 0: never")
    # Retention (gfm_service/services/retention.py): rows the sweep deletes before their blobs. None: forever.
    retain_candidates: int | None = Field(5, ge=0, description="newest unpromoted adapted versions (not rejected) "
                                          "kept per camera; versions a pointer or its history names are always kept")
    retain_rejected_days: float | None = Field(7.0, ge=0, description="rejected adapted versions are deleted after")
    retain_clips_days: float | None = Field(30.0, ge=0, description="clips (uploads, stream snapshots) are deleted "
                                            "after, unless a queued/running job or a kept version needs them")
    ready_probe_interval_s: float = Field(5.0, ge=0, description="/readyz probes the store's writes at most once "
                                          "per this many seconds, answering from the last probe between; 0: every call")

    # Job runner (docs/SCALING.md): a local worker subprocess, or Ray tasks (the `scale` extra).
    runner: Literal["local", "ray"] = Field("local", description="local: one worker subprocess at a time; ray: Ray tasks")
    ray_address: str | None = Field(None, description="Ray cluster, e.g. 10.0.0.5:6379; None: 'auto' (a local head)")
    ray_num_cpus: float = Field(1.0, gt=0, description="CPUs each job's Ray task declares")
    ray_num_gpus: float = Field(0.0, ge=0, description="GPUs each job's Ray task declares (the worker trains on CPU today)")
    ray_max_jobs: int = Field(2, ge=1, description="jobs this replica keeps running on Ray at once")
    max_jobs_per_camera: int = Field(1, ge=1, description="running jobs per camera (Ray runner), across replicas")
    ray_cancel_grace_s: float = Field(10.0, ge=0, description="a cancelled job's time to stop itself before ray.cancel")

    # Threads.
    # one intra-op thread per request: concurrent requests run side by side on the cores, which
    # measured 20-50 % more requests/s at 4-16 clients and with an adaptation job running than
    # 2 threads per forward (21 % less at a single idle client; docs/BENCHMARKS.md)
    api_torch_threads: int = Field(1, ge=1)
    worker_torch_threads: int = Field(1, ge=1)
    adapt_device: str = Field("auto", pattern=f"^(?:{DEVICE_PATTERN})$",
                              description="where adaptation steps run: auto (a GPU the worker sees, e.g. a Ray "
                                          "task's GFM_RAY_NUM_GPUS, else the CPU), cpu, cuda or cuda:N")

    # Model.
    model_variant: str = Field(DEFAULT_VARIANT, description="variant whose shipped weights are the base")
    # None: the input size the checkpoint was trained at (its config); set to override.
    model_width: int | None = Field(None, ge=32)
    model_height: int | None = Field(None, ge=32)
    base_weights: Path | None = Field(None, description="None: models' shipped weights")
    seed: int = 0
    model_cache_size: int = Field(4, ge=1, description="whole-network versions kept loaded (LRU)")
    adapter_cache_bytes: int = Field(1024 * 1024 * 1024, ge=1024 * 1024,
                                     description="bytes of prepared adapters kept loaded (LRU; 0.87 MB each for the "
                                                 "shipped base: about 1,200 cameras in the default 1 GiB)")

    # Inference runtime and batching (gfm_service/services/runtimes.py, batching.py).
    runtime: Literal["auto", "torch", "onnx"] = Field(
        "auto", description="onnx: each version's ONNX export on ONNX Runtime once exported (torch until then, "
                            "and always on CUDA); auto: onnx for the encoders it is faster for, else torch; "
                            "torch: the nn.Module")
    onnx_dir: Path | None = Field(None, description="where ONNX exports are cached; None: <data_dir>/onnx")
    batch_window_ms: float = Field(0.0, ge=0, le=1000,
                                   description="micro-batching window for concurrent requests; 0: off")
    max_batch: int = Field(8, ge=1, le=64, description="most requests in one micro-batched forward")

    # Adaptation defaults.
    default_steps: int = Field(200, ge=1)
    max_steps: int = Field(20000, ge=1)
    learning_rate: float = Field(TrainConfig.lr, gt=0)
    adapt_mode: AdaptMode = Field(AdaptConfig.mode, description="adapter: train and store a 0.9 MB adapter on the "
                                  "parent's base; full: every weight (a 21.8 MB version)")
    adapter_lr_scale: float = Field(AdaptConfig.adapter_lr_scale, gt=0,
                                    description="learning-rate multiplier of adapter mode")
    adapt_min_step_weight: float = Field(LINEAGE_MIN_STEP_WEIGHT, gt=0, le=1, description="a job whose parent descends from n of the "
                                         "camera's adaptations keeps max(1 / (n + 1), this) of its step, so that "
                                         "production is a running mean of the jobs' fits; 1: the whole step")
    adapt_keep_weight: float = Field(LossConfig.w_keep, ge=0, allow_inf_nan=False, description="weight of L_keep, which holds the pixels a "
                                     "clip shows under a pixel of parallax to the parent's prediction; 0: off")
    batch_size: int = Field(TrainConfig.batch_size, ge=1)
    progress_every_s: float = Field(0.5, gt=0)
    min_motion: float = Field(MotionConfig.min_motion, ge=0, description="mean |dI| in [0,1] below: static")
    min_translation_m: float = Field(MotionConfig.min_translation_m, ge=0)
    heldout_fraction: float = Field(SourceConfig.heldout_fraction, gt=0, lt=1)
    gate_max_triplets: int = Field(SourceConfig.max_heldout, ge=1, description="held-out triplets the gate scores")
    seed_adaptation: int = TrainConfig.seed

    # Gate (adaptation/gate/config.py GateConfig documents each default and why).
    gate_margin: float = Field(GateConfig.margin, ge=-1.0, lt=1.0, description="required relative photometric gain, strict")
    gate_max_normal_deg: float = Field(GateConfig.max_normal_deg, gt=0, le=180, description="predicted vs mounting normal")
    gate_height_tolerance: float = Field(GateConfig.height_tolerance, gt=0, description="RANSAC road plane: relative |h_fit/h_c - 1|")
    gate_height_worsening: float = Field(GateConfig.height_worsening, ge=0,
                                         description="largest rise of |h_fit/h_c - 1| over the parent's")
    gate_plane_normal_tolerance_deg: float = Field(GateConfig.plane_normal_tolerance_deg, gt=0, le=90, description="RANSAC plane vs normal head")
    gate_max_road_gamma_gradient: float = Field(GateConfig.max_road_gamma_gradient, gt=0, description="road gamma flatness (per ray slope)")
    gate_canary_margin: float = Field(GateConfig.canary_margin, ge=0, description="allowed relative rise of the canary gamma error")
    gate_canary_depth_margin: float = Field(GateConfig.canary_depth_margin, ge=0, description="allowed relative rise of the canary depth error")
    gate_canary: bool = Field(True, description="score the shipped synthetic canary")
    gate_reference_jobs: int = Field(4, ge=0, description="earlier jobs of the parent's lineage whose held-out "
                                     "triplets the gate scores again (the camera's reference; 0: none)")
    gate_reference_margin: float = Field(GateConfig.reference_margin, ge=0, description="allowed relative rise of "
                                         "the photometric error on the reference triplets (inf: record, never refuse)")

    log_json: bool = True
    log_level: str = "INFO"

    @field_validator("infer_tokens", "read_tokens", "admin_tokens", "camera_tokens")
    @classmethod
    def _tokens_long_enough(cls, tokens: list[str] | dict[str, list[str]]) -> list[str] | dict[str, list[str]]:
        for t in tokens:
            if len(t) < 8:
                raise ValueError("tokens must be at least 8 characters")
        if isinstance(tokens, dict) and not all(tokens.values()):
            raise ValueError("camera_tokens: every token is bound to at least one camera")
        return tokens

    @model_validator(mode="after")
    def _one_kind_per_token(self) -> "Settings":
        kinds = [self.infer_tokens, list(self.camera_tokens), self.read_tokens, self.admin_tokens]
        every = [t for tokens in kinds for t in set(tokens)]
        if len(every) != len(set(every)):
            raise ValueError("a token is listed under two kinds (infer, camera, read, admin): give each one kind")
        return self

    @field_validator("database_url")
    @classmethod
    def _postgres_url(cls, url: str | None) -> str | None:
        if url is not None and not url.startswith(("postgresql://", "postgres://")):
            raise ValueError("database_url: only postgresql:// URLs (leave unset for the embedded SQLite)")
        return url

    @field_validator("blob_url")
    @classmethod
    def _s3_url(cls, url: str | None) -> str | None:
        if url is not None and not url.startswith("s3://"):
            raise ValueError("blob_url: only s3://bucket/prefix URLs (leave unset for local blobs)")
        return url

    @field_validator("model_width", "model_height")
    @classmethod
    def _multiple_of_32(cls, value: int | None) -> int | None:
        if value is not None and value % 32:
            raise ValueError(f"model input sizes must be multiples of 32 (the encoder stride), got {value}")
        return value

    @model_validator(mode="after")
    def _frames_bounds(self) -> "Settings":
        if self.min_clip_frames > self.max_clip_frames:
            raise ValueError("min_clip_frames must be <= max_clip_frames")
        return self

    def gate_config(self) -> GateConfig:
        """The acceptance gate's thresholds from these settings."""
        return GateConfig(
            margin=self.gate_margin,
            max_normal_deg=self.gate_max_normal_deg,
            height_tolerance=self.gate_height_tolerance,
            height_worsening=self.gate_height_worsening,
            plane_normal_tolerance_deg=self.gate_plane_normal_tolerance_deg,
            max_road_gamma_gradient=self.gate_max_road_gamma_gradient,
            canary_margin=self.gate_canary_margin,
            canary_depth_margin=self.gate_canary_depth_margin,
            reference_margin=self.gate_reference_margin,
        )

    @property
    def auth_enabled(self) -> bool:
        return bool(self.infer_tokens or self.camera_tokens or self.read_tokens or self.admin_tokens)

    @property
    def exposed_without_auth(self) -> bool:
        """True when listening beyond loopback with no tokens configured."""
        return self.host not in LOOPBACK_HOSTS and not self.auth_enabled
