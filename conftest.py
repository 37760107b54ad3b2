"""Root pytest hook: with ``--doctest-modules`` (pyproject addopts) every ``.py`` file under
the test paths is collected for doctests, ``conftest.py`` files included, and two of them
share the module name ``conftest`` ("import file mismatch"). They hold fixtures, not
docstring examples: leave them to pytest's plugin loading."""

from __future__ import annotations

from pathlib import Path


def pytest_ignore_collect(collection_path: Path) -> bool | None:
    return True if collection_path.name == "conftest.py" else None
