"""Clip containers: zip / tar archives of ordered images, or a video file (OpenCV).

Archive entries are never extracted to disk: names are validated (no absolute paths, no
``..``, no links or devices) and image bytes are read in memory. Archives are streamed with
running totals (bytes unpacked, entries), so a compression bomb stops at the limit instead
of being unpacked first and measured after. Frames are ordered by
natural sort of their names (``2.png`` before ``10.png``). An optional ``poses.json``
entry holds a list of camera-to-world ``4x4`` matrices, one per frame.
"""

from __future__ import annotations

import bz2
import gzip
import io
import json
import lzma
import re
import tarfile
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import BinaryIO

import cv2
import numpy as np

from gfm_service.errors import BadInput, PayloadTooLarge

__all__ = ["ClipFrames", "read_container", "parse_poses", "load_json"]

_IMAGE_EXT = (".png", ".jpg", ".jpeg")
POSES_ENTRY = "poses.json"


@dataclass(frozen=True)
class ClipFrames:
    """Encoded frame bytes in order, and poses from the archive if it had them."""

    frames: list[bytes]
    poses: list | None
    kind: str


def _natural_key(name: str) -> list[object]:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def _check_entry_name(name: str) -> str:
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name):
        raise BadInput(f"archive: entry {name!r} has an absolute path", code="unsafe_archive_path")
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if ".." in parts:
        raise BadInput(f"archive: entry {name!r} contains '..'", code="unsafe_archive_path")
    return name


def _collect(entries: list[tuple[str, bytes]], max_frames: int, kind: str) -> ClipFrames:
    images = [(n, b) for n, b in entries if n.lower().endswith(_IMAGE_EXT) and not PurePosixPath(n).name.startswith(".")]
    poses = None
    for n, b in entries:
        if PurePosixPath(n).name == POSES_ENTRY:
            poses = load_json(b, f"archive: {POSES_ENTRY}")
    if len(images) > max_frames:
        raise PayloadTooLarge(f"clip: {len(images)} frames exceed the limit of {max_frames}", code="too_many_frames")
    images.sort(key=lambda nb: _natural_key(nb[0]))
    return ClipFrames(frames=[b for _, b in images], poses=poses, kind=kind)


class _Budget:
    """Running totals of one archive read: bytes unpacked and entries seen."""

    def __init__(self, max_bytes: int, max_entries: int) -> None:
        self.max_bytes, self.max_entries = max_bytes, max_entries
        self.bytes = 0
        self.entries = 0

    def add_bytes(self, n: int) -> None:
        self.bytes += n
        if self.bytes > self.max_bytes:
            raise PayloadTooLarge(f"archive: unpacks to more than {self.max_bytes} bytes", code="archive_too_large")

    def add_entry(self, max_frames: int) -> None:
        self.entries += 1
        if self.entries > self.max_entries:
            raise PayloadTooLarge(f"clip: more than {self.entries - 1} entries; the limit is {max_frames} frames",
                                  code="too_many_frames")


class _Capped(io.RawIOBase):
    """A read-only stream over ``inner`` that counts what is read into ``budget`` (so a
    decompressor can never produce more than the budget, whatever the archive claims)."""

    def __init__(self, inner: BinaryIO, budget: _Budget) -> None:
        self.inner, self.budget = inner, budget

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:  # noqa: ANN001 - a writable buffer
        data = self.inner.read(len(b))
        self.budget.add_bytes(len(data))
        b[: len(data)] = data
        return len(data)


def _read_zip(data: bytes, max_frames: int, max_bytes: int) -> ClipFrames:
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise BadInput(f"archive: corrupt zip ({e})", code="corrupt_archive") from e
    budget = _Budget(max_bytes, max_frames + 16)
    with zf:
        infos = [i for i in zf.infolist() if not i.is_dir()]
        if len(infos) > max_frames + 16:
            raise PayloadTooLarge(f"clip: {len(infos)} entries exceed the limit of {max_frames} frames", code="too_many_frames")
        for info in infos:
            _check_entry_name(info.filename)
        if sum(i.file_size for i in infos) > max_bytes:  # declared sizes first: cheap refusal
            raise PayloadTooLarge(f"archive: unpacks to more than {max_bytes} bytes", code="archive_too_large")
        entries = []
        try:
            for info in infos:
                with zf.open(info) as f:  # streamed, counted while it inflates
                    chunks = []
                    while chunk := f.read(1 << 20):
                        budget.add_bytes(len(chunk))
                        chunks.append(chunk)
                entries.append((info.filename, b"".join(chunks)))
        except (zipfile.BadZipFile, OSError, RuntimeError, ValueError, EOFError) as e:
            raise BadInput(f"archive: unreadable zip entry ({e})", code="corrupt_archive") from e
        return _collect(entries, max_frames, "zip")


def _decompressed(data: bytes) -> BinaryIO:
    """A streaming reader of the tar inside ``data`` (gzip, bzip2, xz or plain)."""
    raw = io.BytesIO(data)
    if data[:2] == b"\x1f\x8b":
        return gzip.GzipFile(fileobj=raw, mode="rb")  # type: ignore[return-value]
    if data[:3] == b"BZh":
        return bz2.BZ2File(raw, mode="rb")  # type: ignore[return-value]
    if data[:6] == b"\xfd7zXZ\x00":
        return lzma.LZMAFile(raw, mode="rb")  # type: ignore[return-value]
    return raw


def _read_tar(data: bytes, max_frames: int, max_bytes: int) -> ClipFrames:
    """Stream the tar (``r|``): members are read one by one in order, every decompressed
    byte counts against ``max_bytes`` (headers, skipped members and padding included), and
    the member count against the frame limit, so nothing is unpacked past the limits."""
    budget = _Budget(max_bytes + 64 * 1024, max_frames + 16)  # + tar headers of a legal archive
    entries = []
    try:
        stream = _Capped(_decompressed(data), budget)
        with tarfile.open(fileobj=io.BufferedReader(stream, 1 << 16), mode="r|") as tf:
            for m in tf:
                budget.add_entry(max_frames)
                _check_entry_name(m.name)
                if m.isdir():
                    continue
                if not m.isfile():
                    raise BadInput(f"archive: entry {m.name!r} is a link or device, not a file", code="unsafe_archive_path")
                if m.size > max_bytes:
                    raise PayloadTooLarge(f"archive: unpacks to more than {max_bytes} bytes", code="archive_too_large")
                f = tf.extractfile(m)
                entries.append((m.name, f.read() if f is not None else b""))
    except (tarfile.TarError, OSError, EOFError, lzma.LZMAError, ValueError) as e:
        raise BadInput(f"archive: corrupt tar ({e})", code="corrupt_archive") from e
    return _collect(entries, max_frames, "tar")


def load_json(text: str | bytes, name: str) -> object:
    """``json.loads`` with a 422 naming ``name`` for bad JSON, non-finite numbers and
    nesting too deep to parse (``RecursionError``), instead of a 500."""
    try:
        return json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise BadInput(f"{name}: JSON nested too deeply", code="invalid_poses") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise BadInput(f"{name}: not valid JSON ({e})", code="invalid_poses") from None


def _no_constant(token: str) -> object:
    raise ValueError(f"{token} is not a number JSON allows")


def _read_video(data: bytes, max_frames: int, suffix: str, max_pixels: int | None) -> ClipFrames:
    with tempfile.NamedTemporaryFile(suffix=suffix) as tmp:
        tmp.write(data)
        tmp.flush()
        cap = cv2.VideoCapture(tmp.name)
        frames: list[bytes] = []
        try:
            if not cap.isOpened():
                raise BadInput("video: OpenCV cannot open this file", code="corrupt_video")
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            if max_pixels is not None and w * h > max_pixels:  # from the container, before a frame is decoded
                raise BadInput(f"video: {w}x{h} frames exceed the limit of {max_pixels} pixels", code="image_too_large")
            while True:
                ok, bgr = cap.read()
                if not ok:
                    break
                if len(frames) >= max_frames:
                    raise PayloadTooLarge(f"clip: more than {max_frames} frames", code="too_many_frames")
                ok, buf = cv2.imencode(".png", bgr)
                frames.append(buf.tobytes())
        finally:
            cap.release()
    if not frames:
        raise BadInput("video: no decodable frames", code="corrupt_video")
    return ClipFrames(frames=frames, poses=None, kind="video")


def read_container(data: bytes, max_frames: int, max_unpacked_bytes: int, max_pixels: int | None = None) -> ClipFrames:
    """Frames of a zip, tar (optionally compressed) or mp4/avi upload, by content sniffing.

    Archives whose entries unpack to more than ``max_unpacked_bytes`` are refused (413) as
    soon as the running total passes it (zip: already from the declared sizes).
    """
    if data.startswith(b"PK\x03\x04") or data.startswith(b"PK\x05\x06"):
        return _read_zip(data, max_frames, max_unpacked_bytes)
    if data[4:8] == b"ftyp":
        return _read_video(data, max_frames, ".mp4", max_pixels)
    if data.startswith(b"RIFF") and data[8:12] == b"AVI ":
        return _read_video(data, max_frames, ".avi", max_pixels)
    if data[257:262] == b"ustar" or data[:2] == b"\x1f\x8b" or data[:3] == b"BZh" or data[:6] == b"\xfd7zXZ\x00":
        return _read_tar(data, max_frames, max_unpacked_bytes)
    raise BadInput("clip: unsupported container (zip, tar, mp4 or avi expected)", code="unsupported_clip")


def parse_poses(raw: object, n_frames: int) -> np.ndarray:
    """``(N, 4, 4)`` float64 camera-to-world poses from a JSON list, validated."""
    try:
        poses = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise BadInput(f"poses: not a list of 4x4 matrices ({e})", code="invalid_poses") from e
    if poses.shape != (n_frames, 4, 4):
        raise BadInput(f"poses: expected shape ({n_frames}, 4, 4), got {poses.shape}", code="invalid_poses")
    if not np.isfinite(poses).all():
        raise BadInput("poses: contain NaN or inf", code="invalid_poses")
    if not np.allclose(poses[:, 3], [0, 0, 0, 1], atol=1e-6):
        raise BadInput("poses: bottom row of each matrix must be [0, 0, 0, 1]", code="invalid_poses")
    return poses
