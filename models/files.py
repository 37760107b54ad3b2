"""Files written so that a reader never sees half of one (checkpoints, blobs, reports).

Example:
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> atomic_write_bytes(d / "x.bin", b"abc"); (d / "x.bin").read_bytes()
    b'abc'
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write_bytes"]


def atomic_write_bytes(path: Path, data: bytes, temp_prefix: str | None = None) -> None:
    """Replace ``path`` with ``data`` so that readers see the old file or the new one, never
    a partial one: temp file in the same directory, fsync, rename, fsync the directory.

    Args:
        path: destination file; its directory must exist.
        data: the new contents.
        temp_prefix: name prefix of the temp file (default ``.<name>.``, suffix ``.tmp``).
    """
    prefix = f".{path.name}." if temp_prefix is None else temp_prefix
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
