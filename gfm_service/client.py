"""Python client of the gfm service (httpx).

Example:
    >>> client = GfMClient("http://127.0.0.1:8000", token="...")  # doctest: +SKIP
    >>> client.put_camera("cam1", intrinsics=dict(fx=720, fy=720, cx=320, cy=96, width=640, height=192),
    ...                   camera_height=1.65)  # doctest: +SKIP
    >>> out = client.infer(png_bytes, camera_id="cam1")  # doctest: +SKIP
    >>> out.maps["depth"].shape, out.meta.model_version  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from adaptation.pose_mode import PoseMode
from gfm_service.schemas.adaptations import TERMINAL_STATES, JobEvent, JobPublic
from gfm_service.schemas.cameras import CameraPublic
from gfm_service.schemas.clips import ClipPublic, ClipUploadPublic
from gfm_service.schemas.inference import META_HEADER, InferencePublic
from gfm_service.schemas.models import ModelVersionPublic, ProductionPublic
from gfm_service.schemas.storage import StoragePublic, SweepPublic
from gfm_service.schemas.streams import FrameAppendPublic, FramePublic
from gfm_service.services.encoding import decode_npy_b64

__all__ = ["GfMClient", "GfMAPIError", "InferenceOutput", "ChecksumError"]


class GfMAPIError(Exception):
    """An error response: HTTP status plus the envelope's code and message."""

    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status, self.code, self.message = status, code, message


class ChecksumError(Exception):
    """Downloaded bytes do not match the advertised sha256."""


@dataclass(frozen=True)
class InferenceOutput:
    """Metadata of an inference response and its maps as ``(H, W)`` numpy arrays."""

    meta: InferencePublic
    maps: dict[str, np.ndarray]


def _multipart_fields(fields: dict[str, Any]) -> dict[str, str]:
    out = {}
    for k, v in fields.items():
        if v is None:
            continue
        out[k] = json.dumps(v) if isinstance(v, (list, dict)) else ("true" if v is True else "false" if v is False else str(v))
    return out


class GfMClient:
    """Every endpoint of the v1 API. Errors raise :class:`GfMAPIError`."""

    def __init__(self, base_url: str, token: str | None = None, timeout: float = 60.0,
                 transport: httpx.BaseTransport | None = None) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout, transport=transport)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> "GfMClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _request(self, method: str, url: str, **kw: Any) -> httpx.Response:
        r = self.http.request(method, url, **kw)
        if r.status_code >= 400:
            try:
                err = r.json()["error"]
                raise GfMAPIError(r.status_code, err["code"], err["message"])
            except (ValueError, KeyError, TypeError):
                raise GfMAPIError(r.status_code, "http_error", r.text[:500]) from None
        return r

    # --- operations ---------------------------------------------------------------
    def healthz(self) -> dict[str, Any]:
        return self._request("GET", "/healthz").json()

    def readyz(self) -> dict[str, Any]:
        return self._request("GET", "/readyz").json()

    def metrics(self) -> str:
        return self._request("GET", "/metrics").text

    # --- cameras ------------------------------------------------------------------
    def put_camera(self, camera_id: str, intrinsics: dict[str, float], camera_height: float,
                   mounting: dict[str, Any] | None = None, gamma_min: float | None = None,
                   gamma_max: float | None = None, online_adaptation_every: int = 0,
                   static_mask: list[list[list[float]]] | None = None) -> CameraPublic:
        body: dict[str, Any] = {"intrinsics": intrinsics, "camera_height": camera_height,
                                "online_adaptation_every": online_adaptation_every}
        if static_mask is not None:  # a server from before static masks refuses the field
            body["static_mask"] = static_mask
        if mounting is not None:
            body["mounting"] = mounting
        if gamma_min is not None or gamma_max is not None:
            body |= {"gamma_min": gamma_min, "gamma_max": gamma_max}
        return CameraPublic.model_validate(self._request("PUT", f"/v1/cameras/{camera_id}", json=body).json())

    def get_camera(self, camera_id: str) -> CameraPublic:
        return CameraPublic.model_validate(self._request("GET", f"/v1/cameras/{camera_id}").json())

    def list_cameras(self) -> list[CameraPublic]:
        return [CameraPublic.model_validate(c) for c in self._request("GET", "/v1/cameras").json()["data"]]

    def get_production(self, camera_id: str) -> ProductionPublic:
        return ProductionPublic.model_validate(self._request("GET", f"/v1/cameras/{camera_id}/production").json())

    def promote(self, camera_id: str, version: int) -> ProductionPublic:
        r = self._request("PUT", f"/v1/cameras/{camera_id}/production", json={"version": version})
        return ProductionPublic.model_validate(r.json())

    def rollback(self, camera_id: str) -> ProductionPublic:
        r = self._request("PUT", f"/v1/cameras/{camera_id}/production", json={"rollback": True})
        return ProductionPublic.model_validate(r.json())

    # --- inference ----------------------------------------------------------------
    def infer(self, image: bytes, camera_id: str | None = None, intrinsics: dict[str, float] | None = None,
              camera_height: float | None = None, version: int | None = None, outputs: list[str] | None = None,
              output_size: str = "model", previews: bool = False, npz: bool = False) -> InferenceOutput:
        """Infer one PNG/JPEG. ``npz=True`` uses the binary response (same maps, smaller)."""
        fields = {"camera_id": camera_id, "camera_height": camera_height, "version": version,
                  "outputs": ",".join(outputs) if outputs else None, "output_size": output_size,
                  "previews": previews, "format": "npz" if npz else "json", **(intrinsics or {})}
        r = self._request("POST", "/v1/infer", files={"image": ("image", image)}, data=_multipart_fields(fields))
        if npz:
            meta = InferencePublic.model_validate_json(r.headers[META_HEADER])
            with np.load(io.BytesIO(r.content), allow_pickle=False) as z:
                return InferenceOutput(meta=meta, maps={k: z[k] for k in z.files})
        meta = InferencePublic.model_validate(r.json())
        maps = {}
        if meta.maps is not None:
            for name in ("gamma", "depth", "height", "valid"):
                enc = getattr(meta.maps, name)
                if enc is not None:
                    maps[name] = decode_npy_b64(enc.npy_b64)
        return InferenceOutput(meta=meta, maps=maps)

    # --- streams ------------------------------------------------------------------
    def post_frame(self, camera_id: str, image: bytes, timestamp: float | None = None,
                   pose: list[list[float]] | None = None, infer: bool = False) -> FrameAppendPublic:
        r = self._request("POST", f"/v1/cameras/{camera_id}/frames", files={"image": ("frame", image)},
                          data=_multipart_fields({"timestamp": timestamp, "pose": pose, "infer": infer}))
        return FrameAppendPublic.model_validate(r.json())

    def list_frames(self, camera_id: str) -> list[FramePublic]:
        return [FramePublic.model_validate(f) for f in self._request("GET", f"/v1/cameras/{camera_id}/frames").json()["data"]]

    # --- clips --------------------------------------------------------------------
    def upload_clip(self, camera_id: str, data: bytes | Path, poses: list | None = None, adapt: bool = False,
                    steps: int | None = None, promote: bool = False, filename: str = "clip") -> ClipUploadPublic:
        content = Path(data).read_bytes() if isinstance(data, Path) else data
        r = self._request("POST", "/v1/clips", files={"file": (filename, content)},
                          data=_multipart_fields({"camera_id": camera_id, "poses": poses, "adapt": adapt,
                                                  "steps": steps, "promote": promote}))
        return ClipUploadPublic.model_validate(r.json())

    def get_clip(self, clip_id: int) -> ClipPublic:
        return ClipPublic.model_validate(self._request("GET", f"/v1/clips/{clip_id}").json())

    def list_clips(self, camera_id: str | None = None) -> list[ClipPublic]:
        params = {} if camera_id is None else {"camera_id": camera_id}
        return [ClipPublic.model_validate(c) for c in self._request("GET", "/v1/clips", params=params).json()["data"]]

    def delete_clip(self, clip_id: int) -> None:
        """Delete a clip (409 ``clip_in_use`` while a job or a kept version needs it)."""
        self._request("DELETE", f"/v1/clips/{clip_id}")

    # --- adaptations --------------------------------------------------------------
    def adapt(self, camera_id: str, clip_ids: list[int] | None = None, source: str = "clips",
              base_version: int | None = None, steps: int | None = None, time_budget_s: float | None = None,
              poses: str = PoseMode.auto.value, promote: bool = False, learning_rate: float | None = None) -> JobPublic:
        body = {"camera_id": camera_id, "source": source, "clip_ids": clip_ids or [], "base_version": base_version,
                "steps": steps, "time_budget_s": time_budget_s, "poses": poses, "promote": promote,
                "learning_rate": learning_rate}
        return JobPublic.model_validate(self._request("POST", "/v1/adaptations", json=body).json())

    def rerun(self, job_id: int) -> JobPublic:
        return JobPublic.model_validate(self._request("POST", f"/v1/adaptations/{job_id}/retry").json())

    def get_job(self, job_id: int) -> JobPublic:
        return JobPublic.model_validate(self._request("GET", f"/v1/adaptations/{job_id}").json())

    def list_jobs(self, camera_id: str | None = None, state: str | None = None) -> list[JobPublic]:
        params = {k: v for k, v in {"camera_id": camera_id, "state": state}.items() if v is not None}
        return [JobPublic.model_validate(j) for j in self._request("GET", "/v1/adaptations", params=params).json()["data"]]

    def cancel(self, job_id: int) -> JobPublic:
        return JobPublic.model_validate(self._request("POST", f"/v1/adaptations/{job_id}/cancel").json())

    def events(self, job_id: int, timeout: float = 600.0) -> Iterator[JobEvent]:
        """Server-sent progress events until the job ends."""
        with self.http.stream("GET", f"/v1/adaptations/{job_id}/events", timeout=timeout) as r:
            if r.status_code >= 400:
                r.read()
                self._raise_for(r)
            for line in r.iter_lines():
                if line.startswith("data: "):
                    yield JobEvent.model_validate_json(line[6:])

    def _raise_for(self, r: httpx.Response) -> None:
        err = r.json()["error"]
        raise GfMAPIError(r.status_code, err["code"], err["message"])

    def wait_for(self, job_id: int, timeout: float = 600.0, poll_s: float = 0.5) -> JobPublic:
        """Poll until the job reaches a terminal state; TimeoutError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            job = self.get_job(job_id)
            if job.state in TERMINAL_STATES:
                return job
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {job.state.value} after {timeout} s")
            time.sleep(poll_s)

    # --- registry -----------------------------------------------------------------
    def list_models(self, camera_id: str | None = None, status: str | None = None) -> list[ModelVersionPublic]:
        params = {k: v for k, v in {"camera_id": camera_id, "status": status}.items() if v is not None}
        return [ModelVersionPublic.model_validate(m) for m in self._request("GET", "/v1/models", params=params).json()["data"]]

    def get_model(self, version: int) -> ModelVersionPublic:
        return ModelVersionPublic.model_validate(self._request("GET", f"/v1/models/{version}").json())

    def delete_model(self, version: int) -> None:
        """Delete a version (409 ``version_in_use`` while a pointer, its history, an adapter or a job keeps it)."""
        self._request("DELETE", f"/v1/models/{version}")

    # --- storage ------------------------------------------------------------------
    def storage(self) -> StoragePublic:
        """Bytes and counts per kind and camera, and the retention policy in force."""
        return StoragePublic.model_validate(self._request("GET", "/v1/storage").json())

    def sweep(self) -> SweepPublic:
        """Run the retention policy and the blob sweep now."""
        return SweepPublic.model_validate(self._request("POST", "/v1/storage/sweep").json())

    def import_model(self, weights: bytes | Path, camera_id: str | None = None, parent_id: int | None = None,
                     note: str | None = None) -> ModelVersionPublic:
        """Register a checkpoint, or an adapter file whose base is a version of the service
        (409 ``base_not_found`` otherwise), as an accepted version."""
        content = Path(weights).read_bytes() if isinstance(weights, Path) else weights
        r = self._request("POST", "/v1/models", files={"weights": ("model.safetensors", content)},
                          data=_multipart_fields({"camera_id": camera_id, "parent_id": parent_id, "note": note}))
        return ModelVersionPublic.model_validate(r.json())

    def download_weights(self, version: int, path: Path, format: str = "merged") -> str:  # noqa: A002
        """Stream a version's safetensors to ``path`` (temp file + rename), verifying the
        sha256 against the registry record and the ETag; returns the digest.

        ``format="merged"`` (the default) is a standalone checkpoint for every version (an
        adapter version's base with it merged in: ``merged_sha256``, recorded by the service
        when it first builds it; before that the body is checked against the ETag alone);
        ``"adapter"`` is an adapter version's own 0.9 MB file (``sha256``), which needs its base."""
        record = self.get_model(version)
        expected = record.sha256 if format == "adapter" else record.merged_sha256  # None: first build, ETag only
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        digest = hashlib.sha256()
        with self.http.stream("GET", f"/v1/models/{version}/weights", params={"format": format}) as r:
            if r.status_code >= 400:
                r.read()
                self._raise_for(r)
            etag = r.headers.get("ETag", "").strip('"')
            with open(tmp, "wb") as f:
                for chunk in r.iter_bytes():
                    digest.update(chunk)
                    f.write(chunk)
        got = digest.hexdigest()
        if (expected is not None and got != expected) or (etag and etag != got):
            tmp.unlink(missing_ok=True)
            raise ChecksumError(f"version {version}: sha256 {got}, registry {expected}, ETag {etag or '-'}")
        tmp.replace(path)
        return got
