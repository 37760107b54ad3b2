"""The shell examples of the docs run as a reader runs them (slow: minutes of training and a server).

Each page's ```bash blocks run in order, each with ``bash -e``, in one fresh directory, with the
venv's ``bin`` first on ``PATH`` and ``HOME`` in a temporary directory (the README writes to
``~/gfm-try``). A reader types them into one shell, so what a block sets (variables, ``cd``) is
there for the next block: every block runs with ``set -a`` and the next one starts from the
variables and the directory the previous one ended with. Each block must exit 0.

The service pages (README's first five minutes, docs/HTTP_API.md, docs/CLIENT.md) talk to
``http://127.0.0.1:8000``, the server of the README's first command. Here a real ``gfm serve``
(:class:`live_server.LiveServer`) with the README's defaults (shipped weights at their own
320x96, the default gate) runs on a free port, substituted for 8000. The README's blocks get one
exactly as the first command starts it (no tokens). docs/HTTP_API.md and docs/CLIENT.md share one
for the module with auth turned on as their "Tokens" section says (token files; the blocks get
the tokens as ``GFM_TOKEN`` / ``GFM_INFER_TOKEN``), so a request that forgot its header fails;
with auth off the same commands work, the headers being ignored. docs/CLIENT.md's ```py block
runs in-process against that server.

Not run: ```sh blocks (see tests/test_readme_examples.py) and the README's first block (the
install and ``gfm serve`` themselves: ``.ci/run`` runs those).
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
from contextlib import redirect_stdout
from pathlib import Path

import httpx
import pytest

from live_server import LiveServer
from test_readme_examples import ROOT, fenced_blocks

pytestmark = pytest.mark.slow

DOC_PORT = "8000"
ADMIN, INFER = "admin-doc-token-1", "infer-doc-token-1"
BLOCK_TIMEOUT_S = 900
# LiveServer's speed-ups that change what a reader's server does (model size, gate, batch)
_NOT_THE_READERS = ("GFM_MODEL_WIDTH", "GFM_MODEL_HEIGHT", "GFM_GATE_MARGIN", "GFM_GATE_MAX_NORMAL_DEG",
                    "GFM_GATE_HEIGHT_TOLERANCE", "GFM_BATCH_SIZE")


def page_blocks(page: str, language: str = "bash") -> list[str]:
    return fenced_blocks((ROOT / page).read_text(encoding="utf-8"), language)


def on_port(block: str, port: int) -> str:
    """``block`` talking to ``port`` instead of the README server's 8000."""
    return re.sub(rf"(127\.0\.0\.1|localhost):{DOC_PORT}\b", rf"\g<1>:{port}", block)


def run_blocks(blocks: list[str], workdir: Path, env: dict[str, str], page: str) -> list[str]:
    """Run ``blocks`` in order as one shell would (see the module docstring); returns their stdout."""
    state, cwd_file = workdir / ".doc-shell-vars", workdir / ".doc-shell-cwd"
    keep_out = "PWD|OLDPWD|SHLVL|_|SHELLOPTS|BASHOPTS|BASH_.*"
    outputs = []
    for index, block in enumerate(blocks):
        script = (
            "set -a\n"
            f'if [ -f "{state}" ]; then . "{state}"; fi\n'
            f'if [ -f "{cwd_file}" ]; then cd "$(cat "{cwd_file}")"; fi\n'
            f"{block}\n"
            f'export -p | grep -Ev "^declare -x ({keep_out})=" > "{state}"\n'
            f'pwd > "{cwd_file}"\n'
        )
        proc = subprocess.run(["bash", "-e", "-c", script], cwd=workdir, env=env, capture_output=True, text=True,
                              timeout=BLOCK_TIMEOUT_S)
        with open(workdir / ".doc-shell-transcript", "a", encoding="utf-8") as f:  # to compare with the docs
            f.write(f"=== {page} block {index} (exit {proc.returncode})\n{block}\n--- stdout\n{proc.stdout}"
                    f"--- stderr\n{proc.stderr}\n")
        assert proc.returncode == 0, (
            f"{page} bash block {index} exited {proc.returncode}:\n{block}\n--- stdout (tail)\n"
            f"{proc.stdout[-3000:]}\n--- stderr (tail)\n{proc.stderr[-3000:]}")
        outputs.append(proc.stdout)
    return outputs


def shell_env(home: Path, **extra: str) -> dict[str, str]:
    home.mkdir(parents=True, exist_ok=True)
    venv_bin = str(Path(sys.executable).parent)
    env = {k: v for k, v in os.environ.items() if not k.startswith("GFM_")}
    env.update(PATH=f"{venv_bin}{os.pathsep}{env.get('PATH', '')}", HOME=str(home), OMP_NUM_THREADS="1",
               MKL_NUM_THREADS="1", **extra)
    return env


def _readers_server(data_dir: Path, env: dict[str, str] | None = None) -> LiveServer:
    srv = LiveServer(data_dir, env=env)
    for name in _NOT_THE_READERS:
        srv.env.pop(name, None)
    return srv.start(timeout=300)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """The README's server with auth turned on as docs/HTTP_API.md "Tokens" says."""
    root = tmp_path_factory.mktemp("doc-server")
    (root / "admin.tokens").write_text(f"{ADMIN}\n")
    (root / "infer.tokens").write_text(f"{INFER}\n")
    srv = _readers_server(root / "gfm-data", {"GFM_ADMIN_TOKEN_FILE": str(root / "admin.tokens"),
                                              "GFM_INFER_TOKEN_FILE": str(root / "infer.tokens")})
    yield srv
    srv.stop()


@pytest.fixture()
def open_server(tmp_path_factory):
    """The README's server exactly: no tokens (auth off on loopback)."""
    srv = _readers_server(tmp_path_factory.mktemp("doc-open-server") / "gfm-data")
    yield srv
    srv.stop()


def _service_env(home: Path) -> dict[str, str]:
    return shell_env(home, GFM_TOKEN=ADMIN, GFM_INFER_TOKEN=INFER)


def _get(srv: LiveServer, path: str) -> dict:
    r = httpx.get(srv.url + path, headers={"Authorization": f"Bearer {ADMIN}"}, timeout=30)
    assert r.status_code == 200, r.text
    return r.json()


def test_readme_first_five_minutes(open_server: LiveServer, tmp_path: Path) -> None:
    blocks = page_blocks("README.md")
    assert "gfm serve" in blocks[0]  # the install block: .ci/run runs it
    run_blocks([on_port(b, open_server.port) for b in blocks[1:]], tmp_path, shell_env(tmp_path / "home"), "README.md")
    work = tmp_path / "home" / "gfm-try"
    assert (work / "pred" / "gamma.png").is_file() and (work / "infer.json").is_file()


def test_http_api_walk_through(server: LiveServer, tmp_path: Path) -> None:
    blocks = [on_port(b, server.port) for b in page_blocks("docs/HTTP_API.md")]
    assert len(blocks) >= 6
    outputs = run_blocks(blocks, tmp_path, _service_env(tmp_path / "home"), "docs/HTTP_API.md")
    assert '"scope":"admin","scopes":["infer","ingest","read","admin"],"cameras":null,"auth_enabled":true' in outputs[0]
    assert '"scope":"infer","scopes":["infer"]' in outputs[0]
    # what the walk-through did, seen through the API
    camera = _get(server, "/v1/cameras/cam1")
    assert camera["intrinsics"]["width"] == 128
    models = {m["id"]: m for m in _get(server, "/v1/models?camera_id=cam1")["data"]}
    assert {m["source"] for m in models.values()} >= {"base", "adaptation", "import"}
    jobs = _get(server, "/v1/adaptations?camera_id=cam1")["data"]
    assert jobs and all(j["state"] in ("succeeded", "rejected") for j in jobs), jobs
    history = _get(server, "/v1/cameras/cam1/production")["history"]
    assert [h["action"] for h in history][:2] == ["promote", "rollback"], history
    assert _get(server, "/v1/cameras/cam1/frames")["count"] == 2


def test_client_example(server: LiveServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env = _service_env(tmp_path / "home")
    run_blocks([on_port(b, server.port) for b in page_blocks("docs/CLIENT.md")], tmp_path, env, "docs/CLIENT.md")
    (code,) = page_blocks("docs/CLIENT.md", "py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("GFM_TOKEN", ADMIN)
    out = io.StringIO()
    with redirect_stdout(out):
        exec(compile(on_port(code, server.port), "docs/CLIENT.md py block", "exec"), {"__name__": "doc_client"})  # noqa: S102
    printed = out.getvalue()
    (tmp_path / ".doc-client-output").write_text(printed)  # to compare with the docs
    assert "gate passed: True" in printed and "409 nothing_to_roll_back" in printed, printed
    assert (tmp_path / "cam2-candidate.safetensors").is_file()


def test_cli_page(tmp_path: Path) -> None:
    blocks = page_blocks("docs/CLI.md")
    assert len(blocks) >= 6
    run_blocks(blocks, tmp_path, shell_env(tmp_path / "home"), "docs/CLI.md")
    for name in ("pred/summary.json", "pred-pitched/summary.json", "tiny.safetensors", "ss.safetensors",
                 "depth.safetensors", "wide.adapt.json", "adapted.adapt.json", "adapted-l.adapt.json", "loss.png",
                 "ev.json"):
        assert (tmp_path / name).is_file(), name
