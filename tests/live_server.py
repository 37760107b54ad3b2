"""A real ``gfm serve`` (uvicorn) on a free loopback port, for the end-to-end hostile tests.

Loopback only. Start waits (bounded) for ``/readyz``; stop sends SIGTERM, kill9 SIGKILL.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]

FAST_ENV = {
    "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "GFM_MODEL_WIDTH": "128", "GFM_MODEL_HEIGHT": "64",
    "GFM_API_TORCH_THREADS": "1", "GFM_WORKER_TORCH_THREADS": "1", "GFM_GATE_MARGIN": "-1",
    "GFM_GATE_MAX_NORMAL_DEG": "180", "GFM_GATE_HEIGHT_TOLERANCE": "1000", "GFM_PROGRESS_EVERY_S": "0.1",
    "GFM_BATCH_SIZE": "1", "GFM_LOG_LEVEL": "WARNING",
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def gfm_command() -> list[str]:
    """``gfm`` next to this interpreter (the console script), else the module entry point."""
    script = Path(sys.executable).parent / "gfm"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from gfm_service.cli import main; sys.exit(main())"]


class LiveServer:
    """``gfm serve --data-dir D --port P`` with :data:`FAST_ENV` plus ``env``, less the
    variables named in ``unset``."""

    def __init__(self, data_dir: Path, env: dict[str, str] | None = None, args: list[str] | None = None,
                 unset: tuple[str, ...] = ()) -> None:
        self.data_dir = Path(data_dir)
        self.env = {k: v for k, v in {**os.environ, **FAST_ENV, **(env or {})}.items() if k not in unset}
        self.args = args or []
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = 0
        self.log_path: Path | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 120.0) -> "LiveServer":
        self.port = free_port()
        self.log_path = self.data_dir.parent / f"{self.data_dir.name}-server-{self.port}.log"
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [*gfm_command(), "serve", "--data-dir", str(self.data_dir), "--host", "127.0.0.1", "--port",
             str(self.port), *self.args],
            cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}: {self.log()[-3000:]}")
            try:
                if httpx.get(self.url + "/readyz", timeout=2.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.25)
        self.kill9()
        raise TimeoutError(f"server did not become ready: {self.log()[-3000:]}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""

    def children(self) -> list[int]:
        """Pids of the server's direct children (its adaptation worker while a job runs)."""
        assert self.proc is not None
        pids = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == self.proc.pid:  # field 4 of stat: the parent pid
                pids.append(int(stat.parent.name))
        return pids

    def rss_mb(self) -> float:
        assert self.proc is not None
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        return float("nan")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=30)

    def kill9(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=30)
