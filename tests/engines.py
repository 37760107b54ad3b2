"""Real scale-out engines for the tests, started on loopback by the tests themselves:
PostgreSQL from the Debian package (``initdb`` / ``pg_ctl`` in a temp dir, as an
unprivileged user when we are root, since PostgreSQL refuses to run as root) and moto's
standalone S3 server, and a local Ray head (``ray start --head --block``). Each ``start`` raises :class:`EngineUnavailable` with the reason
when the part cannot start; the fixtures turn that into a skip (or, with
``GFM_TEST_REQUIRE_ENGINES=1`` as CI sets it, into a failure).
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

__all__ = ["EngineUnavailable", "MotoServer", "PostgresServer", "RayHead", "free_port", "S3_ENV"]

S3_ENV = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}
"""Credentials moto accepts (any); the tests put them in the environment of every process."""


class EngineUnavailable(RuntimeError):
    """A real engine could not be started here (the reason is the message)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen[bytes], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise EngineUnavailable(f"{what} exited with code {proc.returncode} before listening")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise EngineUnavailable(f"{what} did not listen on port {port} within {timeout:.0f} s")


def _pg_bindir() -> Path:
    found = shutil.which("pg_ctl")
    if found:
        return Path(os.path.realpath(found)).parent
    dirs = sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda d: int(Path(d).parent.name))
    if not dirs:
        raise EngineUnavailable("PostgreSQL is not installed (apt-get install -y postgresql)")
    return Path(dirs[-1])


class PostgresServer:
    """A throw-away PostgreSQL cluster on a free loopback port (trust auth, user ``gfm``,
    fsync off: test data only)."""

    def __init__(self) -> None:
        self.root: Path | None = None
        self.port = 0
        self._as_user: list[str] = []

    def _run(self, *args: str) -> None:
        r = subprocess.run([*self._as_user, *args], capture_output=True, text=True, timeout=120)
        if r.returncode != 0:
            raise EngineUnavailable(f"{Path(args[0]).name} failed: {(r.stderr or r.stdout).strip()[-800:]}")

    def start(self) -> "PostgresServer":
        bindir = _pg_bindir()
        self.root = Path(tempfile.mkdtemp(prefix="gfm-pg-"))
        if os.geteuid() == 0:  # the postmaster refuses root: run the cluster as nobody
            if shutil.which("runuser") is None:
                raise EngineUnavailable("running as root and runuser is missing")
            nobody = pwd.getpwnam("nobody")
            os.chown(self.root, nobody.pw_uid, nobody.pw_gid)
            self._as_user = ["runuser", "-u", "nobody", "--"]
        data, sock = self.root / "data", self.root / "sock"
        self._run(str(bindir / "initdb"), "-D", str(data), "-U", "gfm", "--auth=trust", "-E", "UTF8", "--no-sync")
        self._run("mkdir", "-p", str(sock))
        self.port = free_port()
        opts = f"-p {self.port} -k {sock} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=200"
        self._run(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(self.root / "postgres.log"), "-w", "-t", "60",
                  "-o", opts, "start")
        self._bindir = bindir
        return self

    def url(self, dbname: str = "postgres") -> str:
        return f"postgresql://gfm@127.0.0.1:{self.port}/{dbname}"

    def create_database(self, location: Path | None = None) -> str:
        """A new empty database, its tables in directory ``location`` when given (a tablespace:
        e.g. a small file system that can be filled up); returns its URL."""
        import psycopg

        name = f"gfm_{uuid.uuid4().hex[:12]}"
        with psycopg.connect(self.url(), autocommit=True) as conn:
            if location is None:
                conn.execute(f'CREATE DATABASE "{name}"')
            else:
                if self._as_user:
                    nobody = pwd.getpwnam("nobody")
                    os.chown(location, nobody.pw_uid, nobody.pw_gid)
                conn.execute(f"CREATE TABLESPACE \"{name}\" LOCATION '{location}'")
                conn.execute(f'CREATE DATABASE "{name}" TABLESPACE "{name}"')
        return self.url(name)

    def stop(self) -> None:
        if self.root is not None and self.port:
            subprocess.run([*self._as_user, str(self._bindir / "pg_ctl"), "-D", str(self.root / "data"),
                            "-m", "fast", "-w", "stop"], capture_output=True, timeout=60)
            shutil.rmtree(self.root, ignore_errors=True)
            self.port = 0


class MotoServer:
    """moto's standalone S3-compatible server (``python -m moto.server``) on loopback, with
    one bucket."""

    bucket = "gfm-test"

    def __init__(self) -> None:
        self.port = 0
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> "MotoServer":
        try:
            import boto3
            import moto.server  # noqa: F401 - the server extra (flask) must be importable
        except ImportError as e:
            raise EngineUnavailable(f"moto[server] / boto3 not installed ({e}): pip install -e '.[scale,test]'") from e
        self.port = free_port()
        self.proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(self.port)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     env={**os.environ, **S3_ENV})
        _wait_port(self.port, self.proc, 60, "moto server")
        boto3.client("s3", endpoint_url=self.endpoint, **_creds()).create_bucket(Bucket=self.bucket)
        return self

    def blob_url(self) -> str:
        """A fresh prefix in the bucket: an empty blob store."""
        return f"s3://{self.bucket}/{uuid.uuid4().hex[:12]}"

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            self.proc = None


def _creds() -> dict[str, str]:
    return {"aws_access_key_id": S3_ENV["AWS_ACCESS_KEY_ID"], "aws_secret_access_key": S3_ENV["AWS_SECRET_ACCESS_KEY"],
            "region_name": S3_ENV["AWS_DEFAULT_REGION"]}


class RayHead:
    """A local Ray head (``ray start --head --block``) with ``num_cpus`` worker slots, in its
    own process group so that stopping it ends exactly the processes it started."""

    def __init__(self, num_cpus: int = 2) -> None:
        self.num_cpus = num_cpus
        self.port = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self.log: Path | None = None

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self) -> "RayHead":
        ray_cli = Path(sys.executable).parent / "ray"
        if not ray_cli.exists():
            raise EngineUnavailable("ray is not installed: pip install -e '.[scale]'")
        self.port = free_port()
        self.log = Path(tempfile.mkstemp(prefix="gfm-ray-head-", suffix=".log")[1])
        self.proc = subprocess.Popen(
            [str(ray_cli), "start", "--head", "--block", f"--port={self.port}", f"--num-cpus={self.num_cpus}",
             "--num-gpus=0", "--include-dashboard=false", "--disable-usage-stats", "--node-ip-address=127.0.0.1"],
            stdout=open(self.log, "ab"), stderr=subprocess.STDOUT, start_new_session=True,
            env={**os.environ, **S3_ENV, "RAY_USAGE_STATS_ENABLED": "0"})  # workers reach moto as the tests do
        _wait_port(self.port, self.proc, 120, "ray head")
        return self

    def stop(self) -> None:
        if self.proc is not None:
            import signal

            try:
                os.killpg(self.proc.pid, signal.SIGTERM)  # --block: SIGTERM stops the node's processes
                self.proc.wait(timeout=30)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            self.proc = None
