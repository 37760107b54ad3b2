"""The code blocks of README.md and docs/*.md run as written (so the docs cannot rot).

Fences say how a block is tested:

- ```python: run here, each block on its own, in a fresh namespace, from a temporary working
  directory (README.md and every docs/*.md page);
- ```bash (README.md, docs/CLI.md, docs/HTTP_API.md, docs/CLIENT.md) and ```py (Python that
  needs the server of the README's first command, docs/CLIENT.md): run by the slow
  ``tests/docs/test_doc_shell_blocks.py``, in order, in one directory, against a real server;
- ```sh: shown, not run (it needs what a test cannot give: the reader's own data, hours of
  training, a database or Ray cluster, a second server);
- no language, ``json``: recorded output.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
SHELL_PAGES = ("README.md", "docs/CLI.md", "docs/HTTP_API.md", "docs/CLIENT.md")
"""Pages whose ```bash blocks tests/docs/test_doc_shell_blocks.py runs."""
UNRUN_BASH_PAGES = {"docs/DEPENDENCIES.md": "CI maintenance commands (a fresh venv, pip freeze)"}
"""Pages whose ```bash blocks no test runs, and why."""

_FENCE = re.compile(r"^```([A-Za-z0-9_+-]*)[^\n]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)


def fenced_blocks(text: str, language: str) -> list[str]:
    """Bodies of the fenced blocks of a Markdown text whose info string is ``language``, in order."""
    return [body for lang, body in _FENCE.findall(text) if lang == language]


def python_blocks(text: str) -> list[str]:
    """Bodies of the ```python fenced blocks of a Markdown text, in order."""
    return fenced_blocks(text, "python")


def page_name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


BLOCKS = [(page_name(p), i, body) for p in PAGES for i, body in enumerate(python_blocks(p.read_text(encoding="utf-8")))]


def test_docs_have_python_examples() -> None:
    pages = {name for name, _, _ in BLOCKS}
    assert {"docs/LIBRARY.md", "docs/METHOD.md"} <= pages
    assert len(BLOCKS) >= 5


def test_block_extraction() -> None:
    text = "a\n```python\nx = 1\n```\n```py\nnot run\n```\n```\nout\n```\n```python\ny = 2\n```\n```bash\nls\n```\n"
    assert python_blocks(text) == ["x = 1\n", "y = 2\n"]
    assert fenced_blocks(text, "bash") == ["ls\n"]
    assert fenced_blocks(text, "") == ["out\n"]


@pytest.mark.parametrize(("page", "index", "code"), BLOCKS, ids=[f"{name}#{i}" for name, i, _ in BLOCKS])
def test_python_block_runs(page: str, index: int, code: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    compiled = compile(code, f"{page} python block {index}", "exec")
    exec(compiled, {"__name__": f"doc_block_{index}"})  # noqa: S102 - executing our own documentation


def test_every_bash_block_is_run_or_excused() -> None:
    """```bash means "a test runs this": a page outside SHELL_PAGES fences its commands ```sh."""
    stray = [page_name(p) for p in PAGES
             if fenced_blocks(p.read_text(encoding="utf-8"), "bash")
             and page_name(p) not in SHELL_PAGES and page_name(p) not in UNRUN_BASH_PAGES]
    assert not stray, f"```bash blocks that no test runs (fence them ```sh, or run them): {stray}"


def test_no_link_leaves_the_repository() -> None:
    """No link or path in the prose points outside the clone (``../shared/...`` and the like).
    Markdown links resolve from their page; paths in backticks are repository-relative, as
    everywhere in these docs. Commands inside code blocks may ``cd`` around."""
    outside = []
    for p in PAGES:
        prose = _FENCE.sub("", p.read_text(encoding="utf-8"))
        outside += [(page_name(p), m) for m in re.findall(r"\]\(([^)\s]+)\)", prose)
                    if "://" not in m and not (p.parent / m).resolve().is_relative_to(ROOT)]
        outside += [(page_name(p), m) for m in re.findall(r"`(\.\./[^`\s]*)", prose)
                    if not (ROOT / m).resolve().is_relative_to(ROOT)]
    assert not outside, f"paths that leave the repository: {outside}"


def test_docs_name_only_shipped_weight_files() -> None:
    """Every ``models/weights/<name>.safetensors`` the README and docs mention exists (no claimed files)."""
    named = {n for p in PAGES for n in re.findall(r"models/weights/([A-Za-z0-9_.-]+\.safetensors)",
                                                    p.read_text(encoding="utf-8"))}
    missing = sorted(n for n in named if not (ROOT / "models" / "weights" / n).is_file())
    assert not missing, f"docs name weight files that models/weights lacks: {missing}"


def test_readme_starts_with_the_two_command_block() -> None:
    text = README.read_text(encoding="utf-8")
    start = text.index("```bash\n")
    block = text[start:text.index("```\n", start + 8) + 4]
    assert "gfm serve" in block and "python -m pytest -q" in block
    assert text.index("## ") > start, "the two-command block must come before the first section"


def test_readme_is_short() -> None:
    """The README reads in five minutes; the reference lives in docs/."""
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 150
