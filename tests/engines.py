"""Real scale-out engines for the tests, started on loopback by the tests themselves:
PostgreSQL from the Debian package (``initdb`` / ``pg_ctl`` in a temp dir, as an
unprivileged user when we are root, since PostgreSQL refuses to run as root) and moto's
standalone S3 server, and a local Ray head (``ray start --head --block``) with token
authentication on. Each ``start`` raises :class:`EngineUnavailable` with the reason when the
part, or the Python client the tests talk to it with, is missing; the fixtures turn that into
a skip (or, with ``GFM_TEST_REQUIRE_ENGINES=1`` as CI sets it, into a failure), and so does
:func:`client_module` for a test module that imports an engine's client itself.
"""

from __future__ import annotations

import glob
import importlib
import os
import pwd
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from types import ModuleType
from typing import NoReturn

__all__ = ["EngineUnavailable", "MotoServer", "PostgresServer", "RayHead", "S3_ENV", "client_module", "free_port",
           "unavailable"]

S3_ENV = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}
"""Credentials moto accepts (any); the tests put them in the environment of every process."""


class EngineUnavailable(RuntimeError):
    """A real engine could not be started here (the reason is the message)."""


def unavailable(reason: str) -> NoReturn:
    """Skip the test (or the whole module, at import) because an engine is missing here; with
    ``GFM_TEST_REQUIRE_ENGINES=1`` (CI) fail instead, naming it."""
    import pytest

    if os.environ.get("GFM_TEST_REQUIRE_ENGINES") == "1":
        pytest.fail(f"required engine did not start: {reason}", pytrace=False)
    pytest.skip(f"engine not available here: {reason}", allow_module_level=True)


def _import_client(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ImportError as e:
        raise EngineUnavailable(f"the Python package {name!r} is not installed ({e}): pip install -e '.[dev]'") from e


def client_module(name: str) -> ModuleType:
    """Import an engine's Python client (``psycopg``, ``boto3``), or :func:`unavailable`."""
    try:
        return _import_client(name)
    except EngineUnavailable as e:
        unavailable(str(e))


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
        _import_client("psycopg")  # the store and the tests talk to it with psycopg 3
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

    def drop_database(self, url: str) -> None:
        """Drop a database made by :meth:`create_database` (its connections ended first) and its
        tablespace, if it has one: a tablespace whose directory goes away (an unmounted small file
        system) would otherwise fail the cluster's later writes of its pages."""
        import psycopg

        name = url.rsplit("/", 1)[1]
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
            conn.execute(f'DROP TABLESPACE IF EXISTS "{name}"')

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
        boto3 = _import_client("boto3")
        _import_client("moto.server")  # the server extra (flask) must be importable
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
    """A local Ray head (``ray start --head --block``) with ``num_cpus`` worker slots and token
    authentication on (Ray >= 2.52; the default from 2.61), in its own process group so that
    stopping it ends exactly the processes it started.

    The token is generated here and lives only in a 0600 file; every process that joins the
    cluster (this test process, a replica, the head's workers) finds it through :attr:`env`
    (``RAY_AUTH_MODE=token``, ``RAY_AUTH_TOKEN_PATH``), never as an argument."""

    def __init__(self, num_cpus: int = 2) -> None:
        self.num_cpus = num_cpus
        self.port = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self.log: Path | None = None
        self.root: Path | None = None

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @property
    def token_path(self) -> Path:
        assert self.root is not None, "start the head first"
        return self.root / "auth_token"

    @property
    def env(self) -> dict[str, str]:
        """What a process needs in its environment to join this cluster."""
        return {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(self.token_path)}

    def start(self) -> "RayHead":
        ray_cli = Path(sys.executable).parent / "ray"
        if not ray_cli.exists():
            raise EngineUnavailable("ray is not installed: pip install -e '.[dev]'")
        self.root = Path(tempfile.mkdtemp(prefix="gfm-ray-"))
        fd = os.open(self.token_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_hex(32))
        self.port = free_port()
        self.log = self.root / "head.log"
        env = {**os.environ, **S3_ENV, **self.env, "RAY_USAGE_STATS_ENABLED": "0"}  # workers reach moto as the tests do
        env.pop("RAY_AUTH_TOKEN", None)  # the file is the one source
        self.proc = subprocess.Popen(
            [str(ray_cli), "start", "--head", "--block", f"--port={self.port}", f"--num-cpus={self.num_cpus}",
             "--num-gpus=0", "--include-dashboard=false", "--disable-usage-stats", "--node-ip-address=127.0.0.1"],
            stdout=open(self.log, "ab"), stderr=subprocess.STDOUT, start_new_session=True, env=env)
        try:
            _wait_port(self.port, self.proc, 120, "ray head")
        except EngineUnavailable as e:
            raise EngineUnavailable(f"{e}; its log ends: {self.log.read_text(errors='replace')[-600:]}") from e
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
        if self.root is not None:
            shutil.rmtree(self.root, ignore_errors=True)
            self.root = None
