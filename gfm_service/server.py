"""Serving entry points for the CLI (``gfm serve``) and for ``python -m gfm_service.server``.

The CLI owner calls :func:`add_serve_arguments` on its ``serve`` sub-parser and then
``run_server(settings_from_args(args))``. Flags override ``GFM_*`` environment variables,
which override the defaults of :class:`~gfm_service.settings.Settings`.

Tokens: prefer ``--admin-token-file`` / ``--read-token-file`` / ``--infer-token-file`` /
``--camera-token-file`` (or the environment: ``GFM_ADMIN_TOKEN_FILE`` and the like, or
``GFM_ADMIN_TOKENS='["..."]'``): a token given as ``--admin-token`` is visible to every local
user in ``ps``. Token files hold one token per line (a camera token file: the token, then its
cameras separated by commas: ``tok-a1b2c3d4 cam-a,cam-b``); blank lines and lines starting with
``#`` are ignored.

Output: with ``log_json`` (the default) every line the server writes is a JSON object on
stderr (:func:`gfm_service.logs.configure_logging`: uvicorn's lines and Python warnings
included). Once the socket is bound, one line names the URL, whatever the log level::

    {"ts": ..., "level": "INFO", "logger": "gfm_service.server.listening",
     "msg": "listening on http://127.0.0.1:8000", "url": "http://127.0.0.1:8000", ...}
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
from collections.abc import Sequence
from pathlib import Path

import uvicorn

from gfm_service.logs import configure_logging
from gfm_service.settings import Settings

__all__ = ["add_serve_arguments", "settings_from_args", "command_line_notes", "run_server", "main", "read_token_file",
           "listening_url"]

log = logging.getLogger("gfm_service.server")
listening_log = logging.getLogger("gfm_service.server.listening")
"""Says the URL once the socket is bound; at INFO even when ``log_level`` is higher."""

TOKENS_IN_PS = "tokens given on the command line are visible in ps; use --admin-token-file / --infer-token-file"

_FLAGS: dict[str, tuple[type, str]] = {
    "data_dir": (Path, "data directory (SQLite + blobs), default ./gfm-data"),
    "host": (str, "bind address, default 127.0.0.1"),
    "port": (int, "port, default 8000"),
    "base_weights": (Path, "base checkpoint (default: the weights models ships, else an untrained init)"),
    "model_width": (int, "model input width (multiple of 32), default: the checkpoint's own"),
    "model_height": (int, "model input height (multiple of 32), default: the checkpoint's own"),
    "max_upload_bytes": (int, "largest accepted upload"),
    "max_image_pixels": (int, "largest accepted image (width x height)"),
    "max_clip_frames": (int, "most frames per clip"),
    "max_queue_length": (int, "queued + running jobs before 429"),
    "stream_buffer_size": (int, "frames kept per camera stream"),
    "api_torch_threads": (int, "torch threads of the API process"),
    "worker_torch_threads": (int, "torch threads of the adaptation worker"),
    "gate_margin": (float, "required relative photometric improvement"),
    "gate_max_normal_deg": (float, "largest normal deviation from the mounting (deg)"),
    "gate_height_tolerance": (float, "largest relative error of the implied camera height"),
    "log_level": (str, "DEBUG, INFO, WARNING, ..."),
}


def add_serve_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the common settings as ``--data-dir``-style flags (all optional)."""
    for name, (kind, help_text) in _FLAGS.items():
        parser.add_argument("--" + name.replace("_", "-"), dest=name, type=kind, default=None, help=help_text)
    parser.add_argument("--infer-token", dest="infer_tokens", action="append", default=None,
                        help="bearer token with the infer scope (repeatable; visible in ps: prefer --infer-token-file)")
    parser.add_argument("--admin-token", dest="admin_tokens", action="append", default=None,
                        help="bearer token with the admin scope (repeatable; visible in ps: prefer --admin-token-file)")
    parser.add_argument("--infer-token-file", dest="infer_token_file", type=Path, default=None,
                        help="file of infer-scope tokens, one per line (or GFM_INFER_TOKEN_FILE)")
    parser.add_argument("--read-token-file", dest="read_token_file", type=Path, default=None,
                        help="file of read-scope tokens, one per line (or GFM_READ_TOKEN_FILE)")
    parser.add_argument("--camera-token-file", dest="camera_token_file", type=Path, default=None,
                        help="file of camera-bound tokens, 'TOKEN cam-a,cam-b' per line (or GFM_CAMERA_TOKEN_FILE)")
    parser.add_argument("--admin-token-file", dest="admin_token_file", type=Path, default=None,
                        help="file of admin-scope tokens, one per line (or GFM_ADMIN_TOKEN_FILE)")
    parser.add_argument("--plain-logs", dest="log_json", action="store_false", default=None,
                        help="human-readable logs instead of JSON lines")
    return parser


def read_token_file(path: Path) -> list[str]:
    """Tokens in ``path``, one per line (blank lines and ``#`` comments skipped).

    Raises:
        ValueError: the file cannot be read (the message names it).
    """
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ValueError(f"token file {path}: {e.strerror or e}") from None
    return [line.strip() for line in text.splitlines() if line.strip() and not line.strip().startswith("#")]


def settings_from_args(args: argparse.Namespace) -> Settings:
    """Settings from the environment, overridden by every flag that was given; tokens
    from the token files (flag or ``GFM_*_TOKEN_FILE``) are added to any given directly."""
    names = [*_FLAGS, "infer_tokens", "admin_tokens", "log_json"]
    overrides = {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
    for scope in ("infer", "read", "admin", "camera"):
        path = getattr(args, f"{scope}_token_file", None) or os.environ.get(f"GFM_{scope.upper()}_TOKEN_FILE")
        if path:
            base = overrides.get(f"{scope}_tokens")
            if base is None:
                base = getattr(Settings(), f"{scope}_tokens")  # from GFM_*_TOKENS, if any
            lines = read_token_file(Path(path))
            if scope == "camera":
                overrides["camera_tokens"] = {**base, **dict(_camera_token(line, path) for line in lines)}
            else:
                overrides[f"{scope}_tokens"] = [*base, *lines]
    return Settings(**overrides)


def _camera_token(line: str, path: str | Path) -> tuple[str, list[str]]:
    """``TOKEN cam-a,cam-b`` -> ``(TOKEN, [cam-a, cam-b])`` (a line of a camera token file)."""
    token, _, cameras = line.partition(" ")
    bound = [c.strip() for c in cameras.split(",") if c.strip()]
    if not bound:
        raise ValueError(f"camera token file {path}: a line names no camera (want 'TOKEN cam-a,cam-b')")
    return token, bound


def command_line_notes(args: argparse.Namespace) -> list[str]:
    """Warnings about how the server was started, logged by :func:`run_server` once logging
    is configured (so they are JSON lines too)."""
    return [TOKENS_IN_PS] if getattr(args, "admin_tokens", None) or getattr(args, "infer_tokens", None) else []


def listening_url(host: str, port: int, scheme: str = "http") -> str:
    """``http://HOST:PORT`` (IPv6 hosts in brackets).

    >>> listening_url("127.0.0.1", 8000), listening_url("::1", 8001)
    ('http://127.0.0.1:8000', 'http://[::1]:8001')
    """
    return f"{scheme}://[{host}]:{port}" if ":" in host else f"{scheme}://{host}:{port}"


class _Server(uvicorn.Server):
    """uvicorn's server, logging the URL it listens on once the socket is bound."""

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if not self.started:
            return
        bound = [sock.getsockname() for server in getattr(self, "servers", []) for sock in (server.sockets or [])]
        port = bound[0][1] if bound else self.config.port
        url = listening_url(self.config.host, port, "https" if self.config.ssl else "http")
        listening_log.info(f"listening on {url}", extra={"url": url, "host": self.config.host, "port": port})


def run_server(settings: Settings, notes: Sequence[str] = ()) -> None:
    """Serve the API with uvicorn until interrupted (one process; jobs in a worker process).

    ``notes`` (:func:`command_line_notes`) are logged as warnings after logging is set up.
    """
    configure_logging(settings.log_level, settings.log_json)
    listening_log.setLevel(logging.INFO)
    for note in notes:
        log.warning(note)
    from gfm_service.app import create_app  # after configure_logging: warnings at import are JSON lines too

    config = uvicorn.Config(create_app(settings), host=settings.host, port=settings.port, log_config=None,
                            access_log=False, timeout_graceful_shutdown=10)
    server = _Server(config)
    try:
        server.run()
    except KeyboardInterrupt:  # as uvicorn.run
        pass
    if not server.started:
        raise SystemExit(3)  # uvicorn's STARTUP_FAILURE (bind or lifespan start-up failed; the log says why)


def main(argv: list[str] | None = None) -> None:
    parser = add_serve_arguments(argparse.ArgumentParser(prog="gfm-serve", description="run the gfm service"))
    args = parser.parse_args(argv)
    run_server(settings_from_args(args), command_line_notes(args))


if __name__ == "__main__":
    main()
