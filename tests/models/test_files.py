"""models/files.py: atomic_write_bytes replaces a file whole or not at all."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from models.files import atomic_write_bytes


def test_creates_and_replaces_content_without_leaving_temp_files(tmp_path: Path) -> None:
    target = tmp_path / "weights.bin"
    atomic_write_bytes(target, b"first")
    assert target.read_bytes() == b"first"
    atomic_write_bytes(target, b"second, longer")
    atomic_write_bytes(target, b"3")  # shorter than before: nothing of the old content remains
    assert target.read_bytes() == b"3"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["weights.bin"]


def test_temp_file_is_a_hidden_sibling_with_the_given_prefix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[tuple[str, str]] = []
    real_replace = os.replace

    def spy(src: str, dst: str) -> None:
        seen.append((src, dst))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    atomic_write_bytes(tmp_path / "a.json", b"{}")
    atomic_write_bytes(tmp_path / "b.json", b"{}", temp_prefix="upload-")
    (src_a, dst_a), (src_b, _) = seen
    assert Path(src_a).parent == tmp_path and Path(dst_a) == tmp_path / "a.json"
    assert Path(src_a).name.startswith(".a.json.") and src_a.endswith(".tmp")
    assert Path(src_b).name.startswith("upload-") and not Path(src_a).exists()


def test_failed_rename_keeps_the_old_file_and_removes_the_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "report.json"
    target.write_bytes(b"old")

    def boom(src: str, dst: str) -> None:
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk gone"):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_failure_while_writing_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "x.bin"
    target.write_bytes(b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["x.bin"]


def test_interrupt_during_fsync_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """BaseException (Ctrl-C) too: the temp file is removed and the destination untouched."""
    target = tmp_path / "x.bin"
    target.write_bytes(b"old")

    def interrupted(fd: int) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["x.bin"]


def test_missing_directory_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write_bytes(tmp_path / "absent" / "x.bin", b"data")
